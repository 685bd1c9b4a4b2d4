//! Paths: planar lines and arcs, grouped into runs that are traversed without
//! stopping (tangent-continuous junctions), each run with a jerk-limited
//! rest-to-rest velocity profile, sampled at Ts into pose, velocity and
//! acceleration references (paper §5.3, Fig. 8a).

use std::f64::consts::TAU;
use std::time::Duration;

use nalgebra::Vector3;

use crate::gcode::{self, GcodeError, Move};

/// The default nine-segment path (paper §5.3, Fig. 8a) as G-code, millimetres.
pub const NINE_SEGMENT_NGC: &str = include_str!("../paths/nine-segment.ngc");

/// One reference sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathSample {
    /// Time from the start of the path, s.
    pub t_s: f64,
    /// Pose q = (x, y, φ), m, m, rad (φ = 0: the paths are planar, the
    /// spindle does not turn the platform).
    pub q: Vector3<f64>,
    /// Velocity q̇, m/s, m/s, rad/s.
    pub qd: Vector3<f64>,
    /// Acceleration q̈ (tangential and centripetal), m/s², m/s², rad/s².
    pub qdd: Vector3<f64>,
    /// Speed along the path, m/s (≥ 0).
    pub speed_m_per_s: f64,
    /// Tangential (path) acceleration, m/s²: positive while accelerating,
    /// negative while braking.
    pub path_accel_m_per_s2: f64,
    /// 1-based index of the segment being traversed, 0 while at rest.
    pub segment: usize,
}

/// A planar path element, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Segment {
    /// Straight line.
    Line {
        /// Start point.
        from: [f64; 2],
        /// End point.
        to: [f64; 2],
    },
    /// Circular arc about `center`, counter-clockwise if `ccw` (G3), else
    /// clockwise (G2). Start and end at the same point make a full circle.
    Arc {
        /// Start point.
        from: [f64; 2],
        /// End point.
        to: [f64; 2],
        /// Centre.
        center: [f64; 2],
        /// Direction.
        ccw: bool,
    },
}

impl Segment {
    /// Start point, m.
    pub fn start(&self) -> [f64; 2] {
        match *self {
            Segment::Line { from, .. } | Segment::Arc { from, .. } => from,
        }
    }

    /// End point, m.
    pub fn end(&self) -> [f64; 2] {
        match *self {
            Segment::Line { to, .. } | Segment::Arc { to, .. } => to,
        }
    }

    /// Length, m.
    pub fn length(&self) -> f64 {
        match *self {
            Segment::Line { from, to } => (to[0] - from[0]).hypot(to[1] - from[1]),
            Segment::Arc { .. } => {
                let (r, _, sweep) = self.arc_params();
                r * sweep.abs()
            }
        }
    }

    /// Point, unit tangent and signed curvature (1/m, positive turning left)
    /// at arc length `s` from the start (clamped to the segment).
    pub fn at(&self, s: f64) -> ([f64; 2], [f64; 2], f64) {
        match *self {
            Segment::Line { from, to } => {
                let len = self.length();
                let t = if len > 0.0 {
                    [(to[0] - from[0]) / len, (to[1] - from[1]) / len]
                } else {
                    [1.0, 0.0]
                };
                let s = s.clamp(0.0, len);
                ([from[0] + t[0] * s, from[1] + t[1] * s], t, 0.0)
            }
            Segment::Arc { center, ccw, .. } => {
                let (r, a0, sweep) = self.arc_params();
                let s = s.clamp(0.0, r * sweep.abs());
                let sign = if ccw { 1.0 } else { -1.0 };
                let a = a0 + sign * s / r;
                let (sa, ca) = a.sin_cos();
                let p = [center[0] + r * ca, center[1] + r * sa];
                let t = [-sign * sa, sign * ca];
                (p, t, sign / r)
            }
        }
    }

    /// Distance from the point `p` to the segment (the line between its end
    /// points; the arc between its end points, not the whole circle), m.
    pub fn distance_m(&self, p: [f64; 2]) -> f64 {
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        match *self {
            Segment::Line { from, to } => {
                let d = [to[0] - from[0], to[1] - from[1]];
                let len2 = d[0] * d[0] + d[1] * d[1];
                let u = if len2 > 0.0 {
                    (((p[0] - from[0]) * d[0] + (p[1] - from[1]) * d[1]) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                dist(p, [from[0] + u * d[0], from[1] + u * d[1]])
            }
            Segment::Arc {
                from, to, center, ..
            } => {
                let (r, a0, sweep) = self.arc_params();
                let a = (p[1] - center[1]).atan2(p[0] - center[0]);
                // Angle travelled from the start in the arc's direction.
                let along = if sweep >= 0.0 { a - a0 } else { a0 - a }.rem_euclid(TAU);
                if along <= sweep.abs() {
                    (dist(p, center) - r).abs()
                } else {
                    dist(p, from).min(dist(p, to))
                }
            }
        }
    }

    /// Unit tangent at the start and at the end.
    pub fn end_tangents(&self) -> ([f64; 2], [f64; 2]) {
        let len = self.length();
        (self.at(0.0).1, self.at(len).1)
    }

    /// (radius, start angle, signed sweep in (0, 2π] with the direction's sign).
    fn arc_params(&self) -> (f64, f64, f64) {
        match *self {
            Segment::Line { .. } => (0.0, 0.0, 0.0),
            Segment::Arc {
                from,
                to,
                center,
                ccw,
            } => {
                let r = (from[0] - center[0]).hypot(from[1] - center[1]);
                let a0 = (from[1] - center[1]).atan2(from[0] - center[0]);
                let a1 = (to[1] - center[1]).atan2(to[0] - center[0]);
                let mut sweep = if ccw { a1 - a0 } else { a0 - a1 };
                sweep = sweep.rem_euclid(TAU);
                if sweep < 1e-12 {
                    sweep = TAU;
                }
                (r, a0, if ccw { sweep } else { -sweep })
            }
        }
    }
}

/// Limits and timing of the velocity profile.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProfileLimits {
    /// Largest tangential acceleration and deceleration, m/s². Default 0.5.
    pub accel_m_per_s2: f64,
    /// Largest tangential jerk, m/s³. Default 5 (0.1 s to full acceleration).
    pub jerk_m_per_s3: f64,
    /// Rest at each stop, at the start and at the end. Default 0.2 s.
    pub dwell: Duration,
    /// Junctions whose tangent directions differ by more than this are corners
    /// and make the path stop there, rad. Default 1e-3.
    pub corner_tolerance_rad: f64,
}

impl Default for ProfileLimits {
    fn default() -> Self {
        Self {
            accel_m_per_s2: 0.5,
            jerk_m_per_s3: 5.0,
            dwell: Duration::from_millis(200),
            corner_tolerance_rad: 1e-3,
        }
    }
}

/// A path that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    /// The G-code did not parse.
    #[error(transparent)]
    Gcode(#[from] GcodeError),
    /// No motion at all.
    #[error("the path has no motion")]
    Empty,
    /// A limit or the sample period is not positive and finite.
    #[error("{0} must be positive and finite")]
    Limit(&'static str),
    /// More samples than a path of reasonable length needs (over 10⁷).
    #[error("the path would need {0} samples (more than 10^7)")]
    TooLong(usize),
}

/// A run: consecutive segments traversed without stopping, with one feed.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// (1-based segment index, segment) of the run.
    pub segments: Vec<(usize, Segment)>,
    /// Feed of the run (the lowest programmed feed of its segments), m/s.
    pub feed_m_per_s: f64,
    /// Extra rest after the run (an explicit dwell, G4), s.
    pub extra_dwell_s: f64,
    /// Length, m.
    pub length_m: f64,
    /// Peak speed reached (below the feed on short runs), m/s.
    pub peak_speed_m_per_s: f64,
    /// Start time of the motion, s.
    pub start_s: f64,
    /// Duration of the motion, s.
    pub duration_s: f64,
    profile: SCurve,
}

/// A sampled reference path.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    samples: Vec<PathSample>,
    runs: Vec<Run>,
    ts: Duration,
    /// Where the path starts (and rests before its first run), m.
    start: [f64; 2],
    /// From the start to the end of the last dwell, s.
    total_s: f64,
}

impl Path {
    /// The default nine-segment path (paper §5.3, Fig. 8a) at its programmed
    /// feed 0.1 m/s (F6000), with the default profile limits, sampled at `ts`.
    pub fn nine_segment(ts: Duration) -> Result<Self, PathError> {
        Self::from_gcode(NINE_SEGMENT_NGC, &ProfileLimits::default(), ts)
    }

    /// A path from G-code (see [`crate::gcode`]), starting at the workspace
    /// centre (0, 0).
    pub fn from_gcode(text: &str, limits: &ProfileLimits, ts: Duration) -> Result<Self, PathError> {
        let moves = gcode::parse(text)?;
        Self::from_moves(&moves, limits, ts)
    }

    /// A path from parsed moves. Junctions with a tangent change beyond the
    /// corner tolerance, rapid moves (G0) and dwells (G4) end a run; each run
    /// gets a jerk-limited S-curve from rest to rest.
    pub fn from_moves(
        moves: &[Move],
        limits: &ProfileLimits,
        ts: Duration,
    ) -> Result<Self, PathError> {
        let pos = |v: f64| v > 0.0 && v.is_finite();
        if !pos(limits.accel_m_per_s2) {
            return Err(PathError::Limit("acceleration"));
        }
        if !pos(limits.jerk_m_per_s3) {
            return Err(PathError::Limit("jerk"));
        }
        let ts_s = ts.as_secs_f64();
        if !pos(ts_s) {
            return Err(PathError::Limit("sample period"));
        }
        let dwell = limits.dwell.as_secs_f64();
        let mut runs: Vec<Run> = Vec::new();
        let mut current: Option<Run> = None;
        let mut index = 0;
        let mut last_rapid = false;
        let mut start_point = [0.0, 0.0];
        for mv in moves {
            match *mv {
                Move::Dwell { seconds } => {
                    if let Some(run) = current.take() {
                        runs.push(run);
                    }
                    if let Some(run) = runs.last_mut() {
                        run.extra_dwell_s += seconds;
                    }
                }
                Move::Segment {
                    segment,
                    feed_m_per_s,
                    rapid,
                } => {
                    index += 1;
                    if runs.is_empty() && current.is_none() {
                        start_point = segment.start();
                    }
                    if segment.length() <= 0.0 || !pos(feed_m_per_s) {
                        continue;
                    }
                    let joins = match &current {
                        Some(run) if !rapid && !last_rapid => {
                            let prev = run.segments[run.segments.len() - 1].1;
                            let (_, t_end) = prev.end_tangents();
                            let (t_start, _) = segment.end_tangents();
                            let cos = t_end[0] * t_start[0] + t_end[1] * t_start[1];
                            let cross = t_end[0] * t_start[1] - t_end[1] * t_start[0];
                            cross.atan2(cos).abs() <= limits.corner_tolerance_rad
                        }
                        _ => false,
                    };
                    if !joins {
                        if let Some(run) = current.take() {
                            runs.push(run);
                        }
                        current = Some(Run {
                            segments: Vec::new(),
                            feed_m_per_s,
                            extra_dwell_s: 0.0,
                            length_m: 0.0,
                            peak_speed_m_per_s: 0.0,
                            start_s: 0.0,
                            duration_s: 0.0,
                            profile: SCurve::default(),
                        });
                    }
                    if let Some(run) = current.as_mut() {
                        run.segments.push((index, segment));
                        run.feed_m_per_s = run.feed_m_per_s.min(feed_m_per_s);
                        run.length_m += segment.length();
                    }
                    last_rapid = rapid;
                }
            }
        }
        if let Some(run) = current.take() {
            runs.push(run);
        }
        if runs.is_empty() {
            return Err(PathError::Empty);
        }
        // Timeline: dwell, run, dwell (+ extra), run, …, dwell.
        let mut t = dwell;
        for run in runs.iter_mut() {
            run.profile = SCurve::new(
                run.length_m,
                run.feed_m_per_s,
                limits.accel_m_per_s2,
                limits.jerk_m_per_s3,
            );
            run.peak_speed_m_per_s = run.profile.v;
            run.start_s = t;
            run.duration_s = run.profile.total();
            t += run.duration_s + dwell + run.extra_dwell_s;
        }
        let mut path = Self {
            samples: Vec::new(),
            runs,
            ts,
            start: start_point,
            total_s: t,
        };
        path.samples = path.sample_grid(ts_s)?;
        Ok(path)
    }

    /// The samples at t = k·Ts, k = 0, 1, …, from rest at the start to rest at
    /// the end.
    pub fn samples(&self) -> &[PathSample] {
        &self.samples
    }

    /// The runs (rest-to-rest motions).
    pub fn runs(&self) -> &[Run] {
        &self.runs
    }

    /// The sample period.
    pub fn ts(&self) -> Duration {
        self.ts
    }

    /// Duration from the first to the last sample, s.
    pub fn duration_s(&self) -> f64 {
        self.samples.last().map_or(0.0, |s| s.t_s)
    }

    /// The reference at any time `t_s` from the start (before the start: the
    /// start at rest; after the end: the end at rest). The samples of
    /// [`Self::samples`] are this function at t = k·Ts, bit for bit.
    pub fn sample_at(&self, t_s: f64) -> PathSample {
        let mut rest = self.start;
        for run in &self.runs {
            if t_s >= run.start_s + run.duration_s {
                rest = run.segments[run.segments.len() - 1].1.end();
                continue;
            }
            if t_s > run.start_s {
                return run.sample(t_s);
            }
            break;
        }
        PathSample {
            t_s,
            q: Vector3::new(rest[0], rest[1], 0.0),
            qd: Vector3::zeros(),
            qdd: Vector3::zeros(),
            speed_m_per_s: 0.0,
            path_accel_m_per_s2: 0.0,
            segment: 0,
        }
    }

    /// The same path sampled at another period `ts` (the same runs, profile
    /// and timeline; sample k at t = k·ts).
    pub fn resampled(&self, ts: Duration) -> Result<Self, PathError> {
        let ts_s = ts.as_secs_f64();
        if !(ts_s > 0.0 && ts_s.is_finite()) {
            return Err(PathError::Limit("sample period"));
        }
        let mut p = Self {
            samples: Vec::new(),
            runs: self.runs.clone(),
            ts,
            start: self.start,
            total_s: self.total_s,
        };
        p.samples = p.sample_grid(ts_s)?;
        Ok(p)
    }

    /// The contour error of the point `p` (x, y), m: its distance to the
    /// nearest point of the path's curve (every segment of every run, the
    /// whole line or arc), independent of time — unlike the distance to the
    /// time-matched reference, it does not count a lag along the path.
    pub fn contour_distance_m(&self, p: [f64; 2]) -> f64 {
        self.runs
            .iter()
            .flat_map(|r| r.segments.iter())
            .map(|(_, s)| s.distance_m(p))
            .fold(f64::INFINITY, f64::min)
    }

    fn sample_grid(&self, ts_s: f64) -> Result<Vec<PathSample>, PathError> {
        let count = (self.total_s / ts_s).ceil() as usize + 1;
        if count > 10_000_000 {
            return Err(PathError::TooLong(count));
        }
        Ok((0..count)
            .map(|k| self.sample_at(k as f64 * ts_s))
            .collect())
    }
}

impl Run {
    fn sample(&self, t: f64) -> PathSample {
        let (s, v, a) = self.profile.eval(t - self.start_s);
        // Locate the segment.
        let mut acc = 0.0;
        let mut chosen = self.segments[self.segments.len() - 1];
        let mut local = s;
        for &(i, seg) in &self.segments {
            let len = seg.length();
            if s <= acc + len {
                chosen = (i, seg);
                local = s - acc;
                break;
            }
            acc += len;
            local = s - acc;
        }
        let (p, tan, kappa) = chosen.1.at(local);
        let normal = [-tan[1], tan[0]];
        let an = v * v * kappa;
        PathSample {
            t_s: t,
            q: Vector3::new(p[0], p[1], 0.0),
            qd: Vector3::new(v * tan[0], v * tan[1], 0.0),
            qdd: Vector3::new(
                a * tan[0] + an * normal[0],
                a * tan[1] + an * normal[1],
                0.0,
            ),
            speed_m_per_s: v,
            path_accel_m_per_s2: a,
            segment: chosen.0,
        }
    }
}

/// A symmetric jerk-limited rest-to-rest profile over a length.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct SCurve {
    len: f64,
    /// Peak speed.
    v: f64,
    /// Jerk.
    j: f64,
    /// Jerk phase duration.
    tj: f64,
    /// Acceleration phase duration (three jerk phases).
    ta: f64,
    /// Cruise duration.
    tc: f64,
}

impl SCurve {
    fn new(len: f64, vmax: f64, amax: f64, j: f64) -> Self {
        let times = |v: f64| -> (f64, f64) {
            if v * j >= amax * amax {
                let tj = amax / j;
                (tj, tj + v / amax)
            } else {
                let tj = (v / j).sqrt();
                (tj, 2.0 * tj)
            }
        };
        let (tj, ta) = times(vmax);
        if vmax * ta <= len {
            return Self {
                len,
                v: vmax,
                j,
                tj,
                ta,
                tc: (len - vmax * ta) / vmax,
            };
        }
        // Too short for the feed: the highest speed whose acceleration and
        // braking distance v·Ta(v) fits, by bisection (monotone in v).
        let (mut lo, mut hi) = (0.0, vmax);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            let (_, ta) = times(mid);
            if mid * ta <= len {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (tj, ta) = times(lo);
        Self {
            len,
            v: lo,
            j,
            tj,
            ta,
            tc: ((len - lo * ta) / lo.max(f64::MIN_POSITIVE)).max(0.0),
        }
    }

    fn total(&self) -> f64 {
        2.0 * self.ta + self.tc
    }

    /// (s, v, a) at time t of the acceleration phase.
    fn accel(&self, t: f64) -> (f64, f64, f64) {
        let (j, tj, ta, v) = (self.j, self.tj, self.ta, self.v);
        let ap = j * tj;
        let t = t.clamp(0.0, ta);
        if t < tj {
            (j * t * t * t / 6.0, j * t * t / 2.0, j * t)
        } else if t < ta - tj {
            let v1 = j * tj * tj / 2.0;
            let dt = t - tj;
            (
                j * tj * tj * tj / 6.0 + v1 * dt + ap * dt * dt / 2.0,
                v1 + ap * dt,
                ap,
            )
        } else {
            let tau = ta - t;
            (
                v * ta / 2.0 - v * tau + j * tau * tau * tau / 6.0,
                v - j * tau * tau / 2.0,
                j * tau,
            )
        }
    }

    /// (s, v, a) at time t from the start of the run.
    fn eval(&self, t: f64) -> (f64, f64, f64) {
        let total = self.total();
        if t <= 0.0 {
            (0.0, 0.0, 0.0)
        } else if t < self.ta {
            self.accel(t)
        } else if t < self.ta + self.tc {
            (self.v * self.ta / 2.0 + self.v * (t - self.ta), self.v, 0.0)
        } else if t < total {
            let (s, v, a) = self.accel(total - t);
            (self.len - s, v, -a)
        } else {
            (self.len, 0.0, 0.0)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nine() -> Path {
        Path::nine_segment(Duration::from_millis(20)).expect("the shipped path is valid")
    }

    #[test]
    fn nine_segment_path_has_three_runs_and_three_stops() {
        let p = nine();
        let s = p.samples();
        // Three runs: segments 1–7, 8, 9.
        let runs: Vec<Vec<usize>> = p
            .runs()
            .iter()
            .map(|r| r.segments.iter().map(|(i, _)| *i).collect())
            .collect();
        assert_eq!(runs, vec![vec![1, 2, 3, 4, 5, 6, 7], vec![8], vec![9]]);
        // Starts and ends at rest at the centre.
        let first = s[0];
        let last = s[s.len() - 1];
        assert!(first.q.norm() < 1e-12 && first.speed_m_per_s == 0.0);
        assert!(last.q.norm() < 1e-12 && last.speed_m_per_s == 0.0);
        // Stops: transitions from moving to rest.
        let mut stops = Vec::new();
        for k in 1..s.len() {
            if s[k - 1].speed_m_per_s > 0.0 && s[k].speed_m_per_s == 0.0 {
                stops.push([s[k].q.x, s[k].q.y]);
            }
        }
        assert_eq!(stops.len(), 3, "{stops:?}");
        let expect = [[-0.1, 0.0], [0.1, 0.0], [0.0, 0.0]];
        for (got, want) in stops.iter().zip(expect) {
            assert!(
                (got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9,
                "{got:?}"
            );
        }
        // Exactly three acceleration and three braking stages.
        let stages = |sign: f64| {
            let mut n = 0;
            let mut inside = false;
            for x in s {
                let now = x.path_accel_m_per_s2 * sign > 1e-9;
                if now && !inside {
                    n += 1;
                }
                inside = now;
            }
            n
        };
        assert_eq!(stages(1.0), 3);
        assert_eq!(stages(-1.0), 3);
        // The default feed is reached on the long runs.
        assert!((p.runs()[0].peak_speed_m_per_s - 0.1).abs() < 1e-12);
    }

    #[test]
    fn segments_one_to_seven_are_tangent_continuous_and_limits_hold() {
        let p = nine();
        let run = &p.runs()[0];
        for w in run.segments.windows(2) {
            let (_, a) = w[0].1.end_tangents();
            let (b, _) = w[1].1.end_tangents();
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
            let (e, s) = (w[0].1.end(), w[1].1.start());
            assert!((e[0] - s[0]).abs() < 1e-12 && (e[1] - s[1]).abs() < 1e-12);
        }
        let lim = ProfileLimits::default();
        let ts = 0.02;
        let s = p.samples();
        for k in 0..s.len() {
            assert!(s[k].path_accel_m_per_s2.abs() <= lim.accel_m_per_s2 + 1e-9);
            assert!(s[k].speed_m_per_s <= 0.1 + 1e-12);
            if k > 0 {
                let jerk = (s[k].path_accel_m_per_s2 - s[k - 1].path_accel_m_per_s2) / ts;
                assert!(jerk.abs() <= lim.jerk_m_per_s3 + 1e-6, "jerk {jerk} at {k}");
                // Velocity is the derivative of position (trapezoidal check).
                let dq = (s[k].q - s[k - 1].q) / ts;
                let vm = (s[k].qd + s[k - 1].qd) / 2.0;
                assert!((dq - vm).norm() < 2e-3, "k {k}: {dq} vs {vm}");
            }
        }
        // Stays in the workspace.
        assert!(
            s.iter()
                .all(|x| x.q.x.abs() <= 0.1 + 1e-12 && x.q.y.abs() <= 0.1 + 1e-12)
        );
    }

    #[test]
    fn short_run_does_not_reach_the_feed() {
        let c = SCurve::new(0.001, 0.1, 0.5, 5.0);
        assert!(c.v < 0.1);
        let (s, v, _) = c.eval(c.total());
        assert!((s - 0.001).abs() < 1e-12 && v == 0.0);
        let (s_mid, _, _) = c.eval(c.total() / 2.0);
        assert!((s_mid - 0.0005).abs() < 1e-9);
    }

    #[test]
    fn arcs_have_the_right_geometry() {
        let a = Segment::Arc {
            from: [0.05, 0.0],
            to: [0.05, -0.1],
            center: [0.05, -0.05],
            ccw: false,
        };
        assert!((a.length() - std::f64::consts::PI * 0.05).abs() < 1e-12);
        let (p, t, k) = a.at(a.length() / 2.0);
        assert!((p[0] - 0.1).abs() < 1e-12 && (p[1] + 0.05).abs() < 1e-12);
        assert!((t[1] + 1.0).abs() < 1e-12);
        assert!((k + 20.0).abs() < 1e-9);
        let full = Segment::Arc {
            from: [1.0, 0.0],
            to: [1.0, 0.0],
            center: [0.0, 0.0],
            ccw: true,
        };
        assert!((full.length() - TAU).abs() < 1e-12);
    }

    /// The fixture of the contour tests, byte for byte: out 20 mm along +x,
    /// a counter-clockwise half circle of radius 10 mm about (20, 10) mm, and
    /// the diagonal back to the origin.
    const FIXTURE: &str = "G21 G90 F6000\nG1 X20 Y0\nG3 X20 Y20 I0 J10\nG1 X0 Y0\n";

    #[test]
    fn contour_distance_is_the_distance_to_the_nearest_segment() {
        let p = Path::from_gcode(FIXTURE, &ProfileLimits::default(), Duration::from_millis(2))
            .expect("fixture");
        let d = |x_mm: f64, y_mm: f64| p.contour_distance_m([x_mm * 1e-3, y_mm * 1e-3]) * 1e3;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        // Beside the first line.
        assert!(close(d(10.0, 1.0), 1.0), "{}", d(10.0, 1.0));
        // Outside the half circle, at its apex: 15 − 10 mm.
        assert!(close(d(35.0, 10.0), 5.0), "{}", d(35.0, 10.0));
        // Inside it, 3 mm from the rim.
        assert!(close(d(27.0, 10.0), 3.0), "{}", d(27.0, 10.0));
        // At the arc's centre the diagonal is nearest: 10/√2 mm.
        assert!(
            close(d(20.0, 10.0), 10.0 / 2f64.sqrt()),
            "{}",
            d(20.0, 10.0)
        );
        // Behind the diagonal: its nearest point (15, 15) mm.
        assert!(close(d(0.0, 30.0), 15.0 * 2f64.sqrt()), "{}", d(0.0, 30.0));
        // Left of the arc's circle (not on the arc): the first line is nearest.
        assert!(close(d(12.0, 4.0), 4.0), "{}", d(12.0, 4.0));
        // On the curve: zero.
        assert!(d(30.0, 10.0) < 1e-12 && d(5.0, 5.0) < 1e-12);
        // A clockwise arc: the right half of a circle about the origin, from
        // the top to the bottom.
        let cw = Segment::Arc {
            from: [0.0, 0.01],
            to: [0.0, -0.01],
            center: [0.0, 0.0],
            ccw: false,
        };
        assert!(close(cw.distance_m([0.02, 0.0]), 0.01));
        // The far side of its circle is not on the arc: the nearest point is
        // an end point of the arc, not the rim.
        assert!(close(cw.distance_m([-0.02, 0.0]), 0.02f64.hypot(0.01)));
        let ccw = Segment::Arc {
            from: [0.0, -0.01],
            to: [0.0, 0.01],
            center: [0.0, 0.0],
            ccw: true,
        };
        assert!(close(ccw.distance_m([0.02, 0.0]), 0.01));
        assert!(close(ccw.distance_m([-0.02, 0.0]), 0.02f64.hypot(0.01)));
    }

    #[test]
    fn sample_at_is_the_sampled_path_and_resampling_keeps_the_timeline() {
        let p = nine();
        for s in p.samples() {
            assert_eq!(p.sample_at(s.t_s), *s);
        }
        let fine = p.resampled(Duration::from_millis(2)).expect("2 ms");
        assert_eq!(fine.ts(), Duration::from_millis(2));
        assert!((fine.duration_s() - p.duration_s()).abs() < 0.02);
        for (k, s) in p.samples().iter().enumerate() {
            let Some(&f) = fine.samples().get(k * 10) else {
                // The last 20 ms sample may lie past the end of the 2 ms grid
                // (both end at rest at the same point).
                assert_eq!(s.speed_m_per_s, 0.0);
                continue;
            };
            assert!((f.t_s - s.t_s).abs() < 1e-12);
            assert!(
                (f.q - s.q).norm() < 1e-12 && (f.qd - s.qd).norm() < 1e-9,
                "k {k}"
            );
        }
        // Before the start and after the end: at rest at the ends.
        assert_eq!(p.sample_at(-1.0).q, p.samples()[0].q);
        assert_eq!(p.sample_at(1e3).speed_m_per_s, 0.0);
        assert!(p.resampled(Duration::ZERO).is_err());
    }
}
