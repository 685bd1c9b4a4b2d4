//! A G-code subset for planar paths, as a milling machine's user writes them
//! (RS-274/NGC conventions):
//!
//! - `G0` rapid line, `G1` line at feed, `G2`/`G3` clockwise/counter-clockwise
//!   arc with the centre given by `I`/`J` (offsets from the arc's start point,
//!   always incremental), `G4 P<seconds>` dwell;
//! - `X`, `Y` end point, `F` feed in mm/min (modal), `G90` absolute / `G91`
//!   incremental `X`/`Y`, `G21` millimetres (the only unit; `G20` is refused),
//!   `G17` (XY plane, the only plane), `N` line numbers (ignored), `M2`/`M30`
//!   program end (the rest of the file is ignored);
//! - comments in parentheses and from `;` to the end of the line.
//!
//! The programme starts at the workspace centre (0, 0) in millimetres of the
//! base frame. Every problem is an error with its line and column (1-based),
//! never a panic.

use std::fmt;

use crate::path::Segment;

/// Feed of rapid moves (G0), m/s: 0.1 m/s, the default feed of the paper's path.
pub const RAPID_FEED_M_PER_S: f64 = 0.1;

/// One parsed motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Move {
    /// A line or arc, metres.
    Segment {
        /// Geometry, m.
        segment: Segment,
        /// Programmed feed, m/s.
        feed_m_per_s: f64,
        /// A rapid move (G0): it forms a run of its own.
        rapid: bool,
    },
    /// A dwell (G4): the path stops here for the given time.
    Dwell {
        /// Duration, s.
        seconds: f64,
    },
}

/// A G-code error with its position.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}, column {column}: {kind}")]
pub struct GcodeError {
    /// 1-based line.
    pub line: usize,
    /// 1-based column (characters).
    pub column: usize,
    /// What is wrong.
    pub kind: GcodeErrorKind,
}

/// What is wrong in a G-code line.
#[derive(Debug, Clone, PartialEq)]
pub enum GcodeErrorKind {
    /// A character that does not start a word.
    UnexpectedChar(char),
    /// A letter without a number after it.
    MissingNumber(char),
    /// A number that does not parse or is not finite.
    BadNumber(String),
    /// A `(` comment without `)`.
    UnclosedComment,
    /// A G or M code outside the subset.
    Unsupported(String),
    /// A word given twice in one line.
    Duplicate(char),
    /// Coordinates without a motion mode (no G0/G1/G2/G3 yet).
    NoMotionMode,
    /// A feed move before any F word.
    NoFeed,
    /// A non-positive feed.
    BadFeed(f64),
    /// An arc without I/J, or with a zero radius.
    ArcCentre,
    /// Start and end of an arc at different distances from the centre, mm.
    ArcRadiusMismatch {
        /// Radius at the start, mm.
        start_mm: f64,
        /// Radius at the end, mm.
        end_mm: f64,
    },
    /// G4 without a non-negative P.
    BadDwell,
}

impl fmt::Display for GcodeErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnexpectedChar(c) => write!(f, "unexpected character {c:?}"),
            Self::MissingNumber(c) => write!(f, "word {c} has no number"),
            Self::BadNumber(s) => write!(f, "bad number {s:?}"),
            Self::UnclosedComment => write!(f, "comment '(' not closed on this line"),
            Self::Unsupported(s) => write!(f, "{s} is not supported"),
            Self::Duplicate(c) => write!(f, "word {c} given twice"),
            Self::NoMotionMode => write!(f, "coordinates without a motion mode (G0/G1/G2/G3)"),
            Self::NoFeed => write!(f, "feed move before any F word"),
            Self::BadFeed(v) => write!(f, "feed {v} mm/min must be positive"),
            Self::ArcCentre => write!(f, "arc needs I and/or J giving a nonzero radius"),
            Self::ArcRadiusMismatch { start_mm, end_mm } => write!(
                f,
                "arc end is {end_mm:.4} mm from the centre, the start {start_mm:.4} mm"
            ),
            Self::BadDwell => write!(f, "G4 needs P with a non-negative number of seconds"),
        }
    }
}

/// Arc radius tolerance between start and end, mm (plus 1e-4 relative).
const ARC_TOLERANCE_MM: f64 = 0.01;

#[derive(Clone, Copy, PartialEq)]
enum Motion {
    Rapid,
    Line,
    Cw,
    Ccw,
}

/// Parses a programme into moves (metres, m/s).
pub fn parse(text: &str) -> Result<Vec<Move>, GcodeError> {
    let mut moves = Vec::new();
    let mut motion: Option<Motion> = None;
    let mut absolute = true;
    let mut feed_mm_per_min: Option<f64> = None;
    let mut pos = [0.0_f64, 0.0];
    for (line_idx, raw) in text.lines().enumerate() {
        let line = line_idx + 1;
        let err = |column: usize, kind: GcodeErrorKind| GcodeError { line, column, kind };
        let words = tokenize(raw).map_err(|(c, k)| err(c, k))?;
        let mut g_motion: Option<(Motion, usize)> = None;
        let mut dwell = false;
        let mut end = false;
        let mut vals: [Option<(f64, usize)>; 5] = [None; 5]; // X Y I J P
        for w in &words {
            let slot = |c: char| match c {
                'X' => Some(0),
                'Y' => Some(1),
                'I' => Some(2),
                'J' => Some(3),
                'P' => Some(4),
                _ => None,
            };
            match w.letter {
                'G' => {
                    let code = (w.value * 10.0).round() as i64;
                    match code {
                        0 => g_motion = Some((Motion::Rapid, w.column)),
                        10 => g_motion = Some((Motion::Line, w.column)),
                        20 => g_motion = Some((Motion::Cw, w.column)),
                        30 => g_motion = Some((Motion::Ccw, w.column)),
                        40 => dwell = true,
                        170 | 210 => {}
                        900 => absolute = true,
                        910 => absolute = false,
                        200 => {
                            return Err(err(
                                w.column,
                                GcodeErrorKind::Unsupported("G20 (inches)".into()),
                            ));
                        }
                        _ => {
                            return Err(err(
                                w.column,
                                GcodeErrorKind::Unsupported(format!("G{}", w.text)),
                            ));
                        }
                    }
                }
                'M' => match (w.value * 10.0).round() as i64 {
                    20 | 300 => end = true,
                    _ => {
                        return Err(err(
                            w.column,
                            GcodeErrorKind::Unsupported(format!("M{}", w.text)),
                        ));
                    }
                },
                'F' => {
                    if w.value.is_nan() || w.value <= 0.0 {
                        return Err(err(w.column, GcodeErrorKind::BadFeed(w.value)));
                    }
                    feed_mm_per_min = Some(w.value);
                }
                'N' => {}
                c => match slot(c) {
                    Some(i) => {
                        if vals[i].is_some() {
                            return Err(err(w.column, GcodeErrorKind::Duplicate(c)));
                        }
                        vals[i] = Some((w.value, w.column));
                    }
                    None => {
                        return Err(err(
                            w.column,
                            GcodeErrorKind::Unsupported(format!("word {c}")),
                        ));
                    }
                },
            }
        }
        if let Some((m, _)) = g_motion {
            motion = Some(m);
        }
        if dwell {
            let seconds = match vals[4] {
                Some((p, _)) if p >= 0.0 => p,
                _ => return Err(err(1, GcodeErrorKind::BadDwell)),
            };
            moves.push(Move::Dwell { seconds });
        } else if let Some((_, c)) = vals[4] {
            return Err(err(c, GcodeErrorKind::Unsupported("P without G4".into())));
        }
        let has_xy = vals[0].is_some() || vals[1].is_some();
        let has_ij = vals[2].is_some() || vals[3].is_some();
        if (has_xy || has_ij) && !dwell {
            let first_col = vals.iter().flatten().map(|v| v.1).min().unwrap_or(1);
            let Some(m) = motion else {
                return Err(err(first_col, GcodeErrorKind::NoMotionMode));
            };
            let coord = |i: usize, cur: f64| match vals[i] {
                Some((v, _)) if absolute => v,
                Some((v, _)) => cur + v,
                None => cur,
            };
            let target = [coord(0, pos[0]), coord(1, pos[1])];
            let feed = match m {
                Motion::Rapid => RAPID_FEED_M_PER_S,
                _ => match feed_mm_per_min {
                    Some(f) => f / 60_000.0,
                    None => return Err(err(first_col, GcodeErrorKind::NoFeed)),
                },
            };
            let mm = |p: [f64; 2]| [p[0] / 1000.0, p[1] / 1000.0];
            let segment = match m {
                Motion::Rapid | Motion::Line => {
                    if has_ij {
                        let c = vals[2].or(vals[3]).map_or(first_col, |v| v.1);
                        return Err(err(
                            c,
                            GcodeErrorKind::Unsupported("I/J on a line move".into()),
                        ));
                    }
                    Segment::Line {
                        from: mm(pos),
                        to: mm(target),
                    }
                }
                Motion::Cw | Motion::Ccw => {
                    let i = vals[2].map_or(0.0, |v| v.0);
                    let j = vals[3].map_or(0.0, |v| v.0);
                    let center = [pos[0] + i, pos[1] + j];
                    let r0 = i.hypot(j);
                    let r1 = (target[0] - center[0]).hypot(target[1] - center[1]);
                    if !has_ij || r0 <= 1e-9 {
                        return Err(err(first_col, GcodeErrorKind::ArcCentre));
                    }
                    if (r0 - r1).abs() > ARC_TOLERANCE_MM + 1e-4 * r0 {
                        return Err(err(
                            first_col,
                            GcodeErrorKind::ArcRadiusMismatch {
                                start_mm: r0,
                                end_mm: r1,
                            },
                        ));
                    }
                    Segment::Arc {
                        from: mm(pos),
                        to: mm(target),
                        center: mm(center),
                        ccw: m == Motion::Ccw,
                    }
                }
            };
            moves.push(Move::Segment {
                segment,
                feed_m_per_s: feed,
                rapid: m == Motion::Rapid,
            });
            pos = target;
        }
        if end {
            break;
        }
    }
    Ok(moves)
}

struct Word {
    letter: char,
    value: f64,
    text: String,
    column: usize,
}

/// Splits a line into words, dropping comments and whitespace.
fn tokenize(line: &str) -> Result<Vec<Word>, (usize, GcodeErrorKind)> {
    let chars: Vec<char> = line.chars().collect();
    let mut words = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            i += 1;
        } else if c == ';' {
            break;
        } else if c == '(' {
            match chars[i..].iter().position(|&x| x == ')') {
                Some(off) => i += off + 1,
                None => return Err((i + 1, GcodeErrorKind::UnclosedComment)),
            }
        } else if c.is_ascii_alphabetic() {
            let letter = c.to_ascii_uppercase();
            let column = i + 1;
            i += 1;
            while i < chars.len() && (chars[i] == ' ' || chars[i] == '\t') {
                i += 1;
            }
            let start = i;
            while i < chars.len()
                && (chars[i].is_ascii_digit() || matches!(chars[i], '.' | '+' | '-'))
            {
                i += 1;
            }
            if start == i {
                return Err((column, GcodeErrorKind::MissingNumber(letter)));
            }
            let text: String = chars[start..i].iter().collect();
            let value: f64 = text
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite())
                .ok_or_else(|| (start + 1, GcodeErrorKind::BadNumber(text.clone())))?;
            words.push(Word {
                letter,
                value,
                text,
                column,
            });
        } else {
            return Err((i + 1, GcodeErrorKind::UnexpectedChar(c)));
        }
    }
    Ok(words)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn segs(moves: &[Move]) -> Vec<Segment> {
        moves
            .iter()
            .filter_map(|m| match m {
                Move::Segment { segment, .. } => Some(*segment),
                Move::Dwell { .. } => None,
            })
            .collect()
    }

    #[test]
    fn parses_the_subset() {
        let text = "G21 G90 (mm, absolute)\nF6000\nG1 X10 Y0 ; line\nG3 X20 Y10 I0 J10\nG91 G1 X-5\nG4 P0.5\nG0 X0 Y0\nM2\nG1 X1000 (ignored after M2)";
        let moves = parse(text).expect("valid programme");
        assert_eq!(moves.len(), 5);
        let s = segs(&moves);
        assert_eq!(
            s[0],
            Segment::Line {
                from: [0.0, 0.0],
                to: [0.01, 0.0]
            }
        );
        match s[1] {
            Segment::Arc {
                center, ccw, to, ..
            } => {
                assert!(ccw);
                assert!((center[0] - 0.01).abs() < 1e-15 && (center[1] - 0.01).abs() < 1e-15);
                assert!((to[0] - 0.02).abs() < 1e-15);
            }
            Segment::Line { .. } => panic!("expected an arc"),
        }
        // G91: incremental from (20, 10).
        assert_eq!(s[2].end(), [0.015, 0.01]);
        assert!(matches!(moves[3], Move::Dwell { seconds } if seconds == 0.5));
        match moves[4] {
            Move::Segment {
                rapid,
                feed_m_per_s,
                ..
            } => {
                assert!(rapid);
                assert_eq!(feed_m_per_s, RAPID_FEED_M_PER_S);
            }
            Move::Dwell { .. } => panic!("expected G0"),
        }
        match moves[0] {
            Move::Segment { feed_m_per_s, .. } => assert!((feed_m_per_s - 0.1).abs() < 1e-15),
            Move::Dwell { .. } => panic!("expected G1"),
        }
    }

    #[test]
    fn errors_carry_line_and_column() {
        let cases: &[(&str, usize, usize)] = &[
            ("G1 X10", 1, 4),                  // no feed
            ("F100\nG1 X10 $", 2, 8),          // unexpected char
            ("F100\n\nG2 X10 Y0 I3 J0", 3, 4), // radius mismatch
            ("X5", 1, 1),                      // no motion mode
            ("G20", 1, 1),                     // inches
            ("G1 X1 X2 F10", 1, 7),            // duplicate
            ("G1 (open X1", 1, 4),             // unclosed comment
            ("G1 X F10", 1, 4),                // missing number
            ("G1 X1.2.3 F10", 1, 5),           // bad number
            ("M3", 1, 1),                      // unsupported M
            ("G1 X1 Z2 F10", 1, 7),            // unsupported word
            ("F-1", 1, 1),                     // bad feed
        ];
        for (text, line, column) in cases {
            let e = parse(text).expect_err(text);
            assert_eq!((e.line, e.column), (*line, *column), "{text}: {e}");
            assert!(
                e.to_string()
                    .starts_with(&format!("line {line}, column {column}: "))
            );
        }
    }

    #[test]
    fn shipped_path_parses_into_nine_segments() {
        let moves = parse(crate::path::NINE_SEGMENT_NGC).expect("shipped path parses");
        assert_eq!(segs(&moves).len(), 9);
    }

    proptest! {
        #[test]
        fn never_panics_on_arbitrary_text(s in "\\PC{0,200}") {
            let _ = parse(&s);
        }

        #[test]
        fn never_panics_on_gcode_like_text(s in "([GXYIJFPMN][-+0-9.]{0,6}[ ;()]?){0,20}(\n([GXYIJFPMN][-+0-9.]{0,6}[ ;()]?){0,20}){0,5}") {
            let _ = parse(&s);
        }
    }
}
