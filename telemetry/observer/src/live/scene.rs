//! The robot as a Foxglove 3D scene (`foxglove.SceneUpdate`): each axle a box at its true pose
//! (red while in safe stop), the frame a line through the axles, the target a sphere.

use cfmmr_runtime::wire::TruthSample;
use foxglove::messages::{
    Color, CubePrimitive, LinePrimitive, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, Vector3, line_primitive,
};

/// The scene of one truth sample, for a robot of axles `2 * half_track_m` wide driving to
/// `target` [x_m, y_m, heading_rad].
pub fn scene(t: &TruthSample, target: [f64; 3], half_track_m: f64) -> SceneUpdate {
    let n = (t.n_axles as usize).min(t.axles.len());
    let yaw = |h: f64| Quaternion {
        x: 0.0,
        y: 0.0,
        z: (h / 2.0).sin(),
        w: (h / 2.0).cos(),
    };
    let at = |p: [f64; 3], z: f64| Pose {
        position: Some(Vector3 {
            x: p[0],
            y: p[1],
            z,
        }),
        orientation: Some(yaw(p[2])),
    };
    let colour = |r, g, b| Color { r, g, b, a: 1.0 };
    let axle_colour = |i: usize| {
        if t.safe_stop_mask & (1 << (i as u64 % 64)) != 0 {
            colour(0.9, 0.1, 0.1)
        } else {
            colour(0.2, 0.4, 0.9)
        }
    };
    let cubes = t.axles[..n]
        .iter()
        .enumerate()
        .map(|(i, a)| CubePrimitive {
            pose: Some(at(a.pose, 0.03)),
            size: Some(Vector3 {
                x: 0.08,
                y: 2.0 * half_track_m,
                z: 0.06,
            }),
            color: Some(axle_colour(i)),
        })
        .collect();
    let frame = LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        pose: Some(at([0.0, 0.0, 0.0], 0.0)),
        thickness: 0.02,
        scale_invariant: false,
        points: t.axles[..n]
            .iter()
            .map(|a| foxglove::messages::Point3 {
                x: a.pose[0],
                y: a.pose[1],
                z: 0.06,
            })
            .collect(),
        color: Some(colour(0.3, 0.3, 0.3)),
        ..LinePrimitive::default()
    };
    let entity = |id: &str| SceneEntity {
        frame_id: "world".into(),
        id: id.into(),
        ..SceneEntity::default()
    };
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![
            SceneEntity {
                cubes,
                lines: vec![frame],
                ..entity("robot")
            },
            SceneEntity {
                spheres: vec![SpherePrimitive {
                    pose: Some(at(target, 0.0)),
                    size: Some(Vector3 {
                        x: 0.05,
                        y: 0.05,
                        z: 0.05,
                    }),
                    color: Some(colour(0.1, 0.7, 0.2)),
                }],
                ..entity("target")
            },
        ],
    }
}
