//! The simulator's truth log (CSV) and its metadata (`.meta.toml`), read ONLY
//! for evaluation in the summary — never by the sequence.

use std::path::Path;

use anyhow::Context;

/// The rows and metadata the evaluation needs.
#[derive(Debug, Clone, Default)]
pub struct Truth {
    /// Per cycle: (x, y, φ).
    pub pose: Vec<[f64; 3]>,
    /// Per cycle: true leg lengths, m.
    pub legs: Vec<[f64; 4]>,
    /// Per cycle: the screw-implied lengths of the true motor angles, m
    /// (columns `s1_m`..`s4_m`: what an exact encoder measures, the side
    /// the calibration data refers to); empty in logs without them.
    pub screw_legs: Vec<[f64; 4]>,
    /// Any stroke column nonzero in any row (a limit switch was hit).
    pub limit_hit: bool,
    /// Per leg: the error the simulator put into the calibration data, counts.
    pub reference_error_counts: Option<[f64; 4]>,
    /// The initial pose from the metadata.
    pub initial_pose: Option<[f64; 3]>,
    /// The true robot parameters from the metadata (`[robot]`), for the
    /// antagonism with the true redistribution matrix at the true pose.
    pub robot: Option<robot::RobotParams>,
    /// Which simulated world produced the log: the metadata's top-level
    /// `world` (drive-sim writes `"realistic"` or `"ideal"`); `None` when the
    /// metadata has no such key (logs from before the key existed, whose
    /// world was the ideal one) or there is no metadata.
    pub world: Option<String>,
}

impl Truth {
    /// The world for `summary.json`'s `run.world`: the metadata's `world`,
    /// or `"ideal"` when it is absent (the only world before the key).
    pub fn world_name(&self) -> &str {
        self.world.as_deref().unwrap_or("ideal")
    }
}

/// The columns the evaluation needs.
const REQUIRED: [&str; 7] = ["x_m", "y_m", "phi_rad", "l1_m", "l2_m", "l3_m", "l4_m"];

/// Checks, before any drive moves, that `csv` can serve the evaluation
/// after the run: it can be opened and its header (the first line, which
/// drive-sim writes when it starts) has the columns [`read`] needs. Reads at
/// most 64 KiB.
pub fn check_header(csv: &Path) -> anyhow::Result<()> {
    use std::io::Read;
    let f = std::fs::File::open(csv)
        .with_context(|| format!("{}: cannot open the truth log", csv.display()))?;
    let mut head = Vec::new();
    f.take(64 * 1024)
        .read_to_end(&mut head)
        .with_context(|| format!("{}: cannot read the truth log", csv.display()))?;
    let text = String::from_utf8_lossy(&head);
    let Some(first) = text.lines().next().filter(|_| text.contains('\n')) else {
        anyhow::bail!(
            "{}: no header line (is it drive-sim's --truth file, and has the simulator started?)",
            csv.display()
        );
    };
    let header: Vec<&str> = first.split(',').collect();
    if let Some(missing) = REQUIRED.iter().find(|c| !header.contains(c)) {
        anyhow::bail!(
            "{}: not a truth log: no column `{missing}` in its header",
            csv.display()
        );
    }
    Ok(())
}

/// Wait until the truth log has a complete row for cycle `cycle` (its
/// first column), at most `limit`; true when it has. The simulator's plant
/// writes the log buffered and flushes it once no drive has reported for
/// 2 ms, so the rows of a run's last cycles reach the file a few
/// milliseconds after the run. Reads only the end of the file; a log
/// without a numeric first column is not waited for.
pub fn wait_for_cycle(csv: &Path, cycle: u64, limit: std::time::Duration) -> bool {
    let start = std::time::Instant::now();
    loop {
        match last_cycle(csv) {
            Some(c) if c >= cycle => return true,
            None => return false,
            Some(_) if start.elapsed() >= limit => return false,
            Some(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
        }
    }
}

/// The first column of the log's last complete line as a cycle number:
/// `Some(0)` for a log with only its header (no row yet), `None` when the
/// file cannot be read or its last row has no cycle number.
fn last_cycle(csv: &Path) -> Option<u64> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(csv).ok()?;
    let len = f.metadata().ok()?.len();
    let from = len.saturating_sub(4096);
    f.seek(SeekFrom::Start(from)).ok()?;
    let mut tail = Vec::new();
    f.read_to_end(&mut tail).ok()?;
    let text = String::from_utf8_lossy(&tail);
    let complete = &text[..text.rfind('\n')?];
    let last = complete.rsplit('\n').next()?;
    match last.split(',').next()?.trim().parse::<u64>() {
        Ok(c) => Some(c),
        // the header: no row yet
        Err(_) if from == 0 && !complete.contains('\n') => Some(0),
        Err(_) => None,
    }
}

/// Read `csv` (and `csv` with extension `.meta.toml` if present).
pub fn read(csv: &Path) -> anyhow::Result<Truth> {
    let text = std::fs::read_to_string(csv)
        .with_context(|| format!("{}: cannot read the truth log", csv.display()))?;
    // a last line without its newline is a row the plant is writing now
    // (the world goes on after a run while the drives finish a stop:
    // docs/ARCHITECTURE.md, "Time model"): left out, not an error
    let complete = match text.rfind('\n') {
        Some(end) => &text[..=end],
        None => text.as_str(),
    };
    let mut lines = complete.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("{}: no column `{name}`", csv.display()))
    };
    // REQUIRED's order: x, y, φ, then the four legs.
    let mut required = [0usize; REQUIRED.len()];
    for (c, name) in required.iter_mut().zip(REQUIRED) {
        *c = col(name)?;
    }
    let (pose_cols, leg_cols) = required.split_at(3);
    let screw_cols: Option<Vec<usize>> = (1..=4).map(|i| col(&format!("s{i}_m")).ok()).collect();
    let stroke_cols: Vec<usize> = (1..=4)
        .filter_map(|i| col(&format!("stroke{i}")).ok())
        .collect();
    let mut t = Truth::default();
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |c: usize| -> anyhow::Result<f64> {
            f.get(c)
                .and_then(|s| s.trim().parse::<f64>().ok())
                .with_context(|| {
                    format!(
                        "{}: row {}: column {c} is not a number",
                        csv.display(),
                        n + 2
                    )
                })
        };
        t.pose
            .push([num(pose_cols[0])?, num(pose_cols[1])?, num(pose_cols[2])?]);
        t.legs.push([
            num(leg_cols[0])?,
            num(leg_cols[1])?,
            num(leg_cols[2])?,
            num(leg_cols[3])?,
        ]);
        if let Some(c) = &screw_cols {
            t.screw_legs
                .push([num(c[0])?, num(c[1])?, num(c[2])?, num(c[3])?]);
        }
        if stroke_cols
            .iter()
            .any(|c| num(*c).map(|v| v != 0.0).unwrap_or(false))
        {
            t.limit_hit = true;
        }
    }
    let meta = csv.with_extension("meta.toml");
    if let Ok(m) = std::fs::read_to_string(&meta) {
        let v: toml::Value =
            toml::from_str(&m).with_context(|| format!("{}: not TOML", meta.display()))?;
        if let Some(legs) = v.get("legs").and_then(|l| l.as_array()) {
            let mut e = [f64::NAN; 4];
            for l in legs {
                let node = l.get("node").and_then(|n| n.as_integer()).unwrap_or(0);
                let err = l.get("reference_error_counts").and_then(|x| x.as_float());
                if let (1..=4, Some(err)) = (node, err) {
                    e[(node - 1) as usize] = err;
                }
            }
            t.reference_error_counts = Some(e);
        }
        t.robot = v
            .get("robot")
            .cloned()
            .and_then(|r| r.try_into::<robot::RobotParams>().ok())
            .filter(|r| r.validate().is_ok());
        t.world = v.get("world").and_then(|w| w.as_str()).map(str::to_owned);
        if let Some(p) = v.get("initial_pose") {
            let g = |k: &str| p.get(k).and_then(|x| x.as_float()).unwrap_or(f64::NAN);
            t.initial_pose = Some([g("x_m"), g("y_m"), g("phi_rad")]);
        }
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_waits_for_the_row_of_its_last_cycle() {
        use std::io::Write as _;
        use std::time::Duration;
        let dir = std::env::temp_dir().join(format!("gw-truth-wait-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("truth.csv");
        std::fs::write(&csv, "cycle,x_m\n").unwrap();
        // only the header: cycle 0 is not there yet, and is not waited for long
        assert_eq!(last_cycle(&csv), Some(0));
        std::fs::write(&csv, "cycle,x_m\n0,0.1\n1,0.1\n2,0.").unwrap();
        assert_eq!(
            last_cycle(&csv),
            Some(1),
            "a partial last line is not a row"
        );
        let t0 = std::time::Instant::now();
        assert!(!wait_for_cycle(&csv, 2, Duration::from_millis(50)));
        assert!(t0.elapsed() >= Duration::from_millis(50));
        // the row arrives while the report waits
        let writer = {
            let csv = csv.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(30));
                let mut f = std::fs::OpenOptions::new().append(true).open(&csv).unwrap();
                f.write_all(b"1\n3,0.1\n").unwrap();
            })
        };
        assert!(wait_for_cycle(&csv, 3, Duration::from_secs(10)));
        writer.join().unwrap();
        // no cycle column: not waited for
        std::fs::write(&csv, "x_m,y_m\n0.1,0.2\nx,y\n").unwrap();
        assert!(!wait_for_cycle(&csv, 5, Duration::from_secs(10)));
        assert!(!wait_for_cycle(
            &dir.join("absent.csv"),
            5,
            Duration::from_secs(10)
        ));
    }

    #[test]
    fn the_header_check_and_the_reader_agree_on_the_columns() {
        let dir = std::env::temp_dir().join(format!("gw-truth-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.csv");
        std::fs::write(
            &good,
            "cycle,x_m,y_m,phi_rad,l1_m,l2_m,l3_m,l4_m,stroke1,s1_m,s2_m,s3_m,s4_m\n\
             0,0.1,0.2,0.3,1,2,3,4,0,1.5,2.5,3.5,4.5\n\
             1,0.1,0.2,0.3,1,2,3,4,1,1.5,2.5,3.5,4.5\n",
        )
        .unwrap();
        check_header(&good).unwrap();
        let t = read(&good).unwrap();
        assert_eq!(t.pose, vec![[0.1, 0.2, 0.3]; 2]);
        assert_eq!(t.legs, vec![[1.0, 2.0, 3.0, 4.0]; 2]);
        assert_eq!(t.screw_legs, vec![[1.5, 2.5, 3.5, 4.5]; 2]);
        assert!(t.limit_hit);
        // A row being written (no newline yet) is left out; a garbled
        // complete row is still an error.
        let growing = dir.join("growing.csv");
        std::fs::write(
            &growing,
            "cycle,x_m,y_m,phi_rad,l1_m,l2_m,l3_m,l4_m\n0,0.1,0.2,0.3,1,2,3,4\n1,0.1,0.",
        )
        .unwrap();
        assert_eq!(read(&growing).unwrap().pose.len(), 1);
        std::fs::write(
            &growing,
            "cycle,x_m,y_m,phi_rad,l1_m,l2_m,l3_m,l4_m\n0,0.1,0.2,0.3,1,2,3,4\n1,0.1,0.\n",
        )
        .unwrap();
        assert!(read(&growing).is_err());
        // A header without a leg: refused by both, naming the column.
        let bad = dir.join("bad.csv");
        std::fs::write(&bad, "x_m,y_m,phi_rad,l1_m,l2_m,l3_m\n0,0,0,1,2,3\n").unwrap();
        let e = check_header(&bad).unwrap_err().to_string();
        assert!(e.contains("`l4_m`"), "{e}");
        let e = read(&bad).unwrap_err().to_string();
        assert!(e.contains("`l4_m`"), "{e}");
        // No newline yet: no header.
        let empty = dir.join("empty.csv");
        std::fs::write(&empty, "x_m,y_m").unwrap();
        assert!(check_header(&empty).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
