# A cfmmr Monte Carlo campaign as a Kubernetes Indexed Job: the pod of completion index I runs
# shard I of N = completions and writes /results/shard-I.json on a shared volume.
#
#   kubectl apply -f deploy/k8s-campaign.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/cfmmr-campaign
#
# `--shard auto` reads JOB_COMPLETION_INDEX, which Kubernetes sets in every pod of an Indexed
# Job, and CFMMR_SHARD_COUNT, which it does not: Kubernetes exports no completion count, so the
# Job sets it below and it must equal spec.completions.
#
# The merge, once the Job is complete: a pod that mounts the same claim runs
#   cfmmr campaign --merge /results --out /merged/campaign-result.json --json
# (it refuses a missing or duplicated shard, and shards of another campaign; keep other *.json
# files out of /results). The image is assumed to hold the binary at /usr/local/bin/cfmmr and
# the configs under /opt/cfmmr/configs.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: cfmmr-campaign-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: cfmmr-campaign
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: campaign
          image: cfmmr:latest
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec /usr/local/bin/cfmmr campaign /opt/cfmmr/configs/scout.toml
              --shard auto --out "/results/shard-${JOB_COMPLETION_INDEX}.json"
          env:
            # Must equal spec.completions.
            - name: CFMMR_SHARD_COUNT
              value: "16"
          resources:
            requests:
              cpu: "4"
              memory: 1Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: cfmmr-campaign-results
