//! A line fed one point at a time and kept to what a plot can show: the points are grouped into
//! buckets of `stride` consecutive points and each bucket keeps its lowest and its highest point
//! (in the order they came), so a line keeps its envelope and its spikes; when the buckets are
//! full, neighbours merge and the stride doubles. The first and the last point are always kept.
//! Memory is bounded whatever the run's length (a report of a day-long run draws as much as one
//! of a minute).

/// Buckets a line keeps: at most twice as many points, about two per pixel of a 1000-pixel plot.
pub const BUCKETS: usize = 1024;

/// A point and the order it came in.
type Ranked = (u64, (f64, f64));

/// The lowest and the highest point of a run of consecutive points.
#[derive(Debug, Clone, Copy)]
struct Bucket {
    lo: Ranked,
    hi: Ranked,
}

impl Bucket {
    fn of(p: Ranked) -> Self {
        Self { lo: p, hi: p }
    }

    fn take(&mut self, p: Ranked) {
        if p.1.1 < self.lo.1.1 {
            self.lo = p;
        }
        if p.1.1 > self.hi.1.1 {
            self.hi = p;
        }
    }

    fn merge(mut self, other: Self) -> Self {
        self.take(other.lo);
        self.take(other.hi);
        self
    }
}

/// A line decimated as it is fed (see the module's documentation).
#[derive(Debug, Clone)]
pub struct Decimator {
    stride: u64,
    seen: u64,
    buckets: Vec<Bucket>,
    open: Option<(Bucket, u64)>,
    first: Option<(f64, f64)>,
    last: Option<Ranked>,
}

impl Default for Decimator {
    fn default() -> Self {
        Self {
            stride: 1,
            seen: 0,
            buckets: Vec::with_capacity(BUCKETS),
            open: None,
            first: None,
            last: None,
        }
    }
}

impl Decimator {
    /// One more point of the line.
    pub fn push(&mut self, p: (f64, f64)) {
        let ranked = (self.seen, p);
        self.seen += 1;
        self.first.get_or_insert(p);
        self.last = Some(ranked);
        let (bucket, count) = match self.open.take() {
            Some((mut b, n)) => {
                b.take(ranked);
                (b, n + 1)
            }
            None => (Bucket::of(ranked), 1),
        };
        if count < self.stride {
            self.open = Some((bucket, count));
            return;
        }
        self.buckets.push(bucket);
        if self.buckets.len() == BUCKETS {
            // BUCKETS is even: every bucket has a neighbour.
            let merged = self.buckets.chunks_exact(2).map(|b| b[0].merge(b[1]));
            self.buckets = merged.collect();
            self.stride *= 2;
        }
    }

    /// Points fed.
    pub fn seen(&self) -> u64 {
        self.seen
    }

    /// The line as drawn: the first point, each bucket's lowest and highest in order, the last.
    pub fn points(&self) -> Vec<(f64, f64)> {
        let mut ranked: Vec<Ranked> = Vec::with_capacity(2 * self.buckets.len() + 4);
        let open = self.open.map(|(b, _)| b);
        for b in self.buckets.iter().chain(open.iter()) {
            let (a, z) = if b.lo.0 <= b.hi.0 {
                (b.lo, b.hi)
            } else {
                (b.hi, b.lo)
            };
            ranked.push(a);
            if z.0 != a.0 {
                ranked.push(z);
            }
        }
        if let Some(l) = self.last
            && ranked.last().is_none_or(|r| r.0 != l.0)
        {
            ranked.push(l);
        }
        let mut points: Vec<(f64, f64)> = ranked.into_iter().map(|r| r.1).collect();
        if let Some(f) = self.first
            && points.first() != Some(&f)
        {
            points.insert(0, f);
        }
        points
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_line_is_kept_whole() {
        let mut d = Decimator::default();
        let line: Vec<(f64, f64)> = (0..100).map(|i| (i as f64, (i % 7) as f64)).collect();
        line.iter().for_each(|&p| d.push(p));
        assert_eq!(d.points(), line);
    }

    #[test]
    fn a_long_line_keeps_its_ends_its_spike_and_its_bound() {
        let mut d = Decimator::default();
        let n = 3_000_000u64;
        for i in 0..n {
            let x = i as f64;
            let y = match i {
                1_234_567 => 50.0,
                _ => (x / 1e4).sin(),
            };
            d.push((x, y));
        }
        let p = d.points();
        assert!(p.len() <= 2 * BUCKETS + 2, "{}", p.len());
        assert!(p.len() >= BUCKETS, "{}", p.len());
        assert_eq!(p[0], (0.0, 0.0));
        assert_eq!(p.last().map(|p| p.0), Some((n - 1) as f64));
        assert!(p.contains(&(1_234_567.0, 50.0)), "the spike survives");
        assert!(p.windows(2).all(|w| w[0].0 < w[1].0), "in order");
        let low = p.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        assert!(low < -0.9999, "the envelope survives: {low}");
    }
}
