//! CSV markers: a plain, documented table for sensors with positions and, optionally, orientations.
//!
//! # Format
//!
//! ```text
//! # rate_hz=120                     optional comment lines: `# key=value`
//! # up=Z
//! frame,time_s,LASI_x,LASI_y,LASI_z,imu1_x,imu1_y,imu1_z,imu1_qw,imu1_qx,imu1_qy,imu1_qz
//! 1,0,0.12,0.40,0.91,,,,1,0,0,0
//! 2,0.008333333333333333,0.12,0.41,0.91,0.5,0.2,1.1,1,0,0,0
//! ```
//!
//! - The header is `frame,time_s`, then for every sensor `name_x,name_y,name_z` (any order, names
//!   in order of first appearance) and, for sensors that measure an orientation, `name_qw,name_qx,
//!   name_qy,name_qz` (world from sensor, normalised on reading). A sensor has all three position
//!   columns, and all four orientation columns or none.
//! - An empty (or `NaN`) cell is missing. A position is valid when its three cells are present; an
//!   orientation is kept when its four cells are present (so an orientation-only sensor has an
//!   invalid position and `Some` orientation). Partly filled samples are read as missing, with a
//!   warning in `metadata["warnings"]`.
//! - Lengths are in file units; the reader multiplies them by `units_m` (metres per unit). The writer
//!   writes metres.
//! - The rate is `# rate_hz=...` when present, else the median step of `time_s`. `# up=X|Y|Z` gives
//!   [`Recording::up`] (Z when absent); other `# key=value` lines go to the metadata.
//! - Cells may be double-quoted (`"a,b"`, `""` for a quote), on one line.
//!
//! Every error names the line and column (1-based).
//!
//! ```
//! use primo::recordings::csv::read_markers_csv_str;
//! use std::path::Path;
//!
//! let text = "frame,time_s,HEAD_x,HEAD_y,HEAD_z\n1,0,10,20,1700\n2,0.01,,,\n";
//! let rec = read_markers_csv_str(text, 0.001, Path::new("m.csv")).unwrap();
//! assert_eq!(rec.rate_hz, 100.0);
//! assert!((rec.sample(0, 0).position.z - 1.7).abs() < 1e-12);
//! assert!(!rec.sample(1, 0).valid);
//! ```

use super::trc::{split_lines, text_of};
use super::{
    check_sample_budget, parse_up_axis, Implausible, Location, Recording, RecordingError, Sample, MAX_SENSORS,
};
use crate::skeleton::UpAxis;
use glam::{DQuat, DVec3};
use std::fmt::Write as _;
use std::path::Path;

const SUFFIXES: [&str; 7] = ["_qw", "_qx", "_qy", "_qz", "_x", "_y", "_z"];
/// Component index of each suffix: x, y, z, qw, qx, qy, qz.
const COMPONENT: [usize; 7] = [3, 4, 5, 6, 0, 1, 2];

/// Reads a marker CSV file whose lengths are in units of `units_m` metres.
pub fn read_markers_csv(path: &Path, units_m: f64) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
    read_markers_csv_str(&text_of(bytes), units_m, path)
}

/// How a line failed to split.
enum SplitError {
    /// A malformed quoted cell, at this column.
    Quote(usize),
    /// A non-blank cell beyond the allowed number, at this column.
    TooMany(usize),
}

/// Keeps a cell when fewer than `keep` are kept, else only counts it (a blank one).
fn store(cells: &mut Vec<String>, total: &mut usize, keep: usize, cell: String) -> Result<(), SplitError> {
    *total += 1;
    if cells.len() < keep {
        cells.push(cell);
    } else if !cell.is_empty() {
        return Err(SplitError::TooMany(*total));
    }
    Ok(())
}

/// Splits one CSV line into at most `keep` cells; cells beyond them must be blank (trailing
/// separators) and are counted, not stored, so that a line of separators costs no memory.
/// `Ok((cells, total))`, with `total` the number of cells on the line.
fn split_csv(line: &str, keep: usize) -> Result<(Vec<String>, usize), SplitError> {
    let mut cells = Vec::new();
    let mut total = 0usize;
    let mut chars = line.chars().peekable();
    loop {
        let col = total + 1;
        let mut cell = String::new();
        while chars.peek().is_some_and(|c| *c == ' ' || *c == '\t') {
            chars.next();
        }
        if chars.peek() == Some(&'"') {
            chars.next();
            loop {
                match chars.next() {
                    Some('"') if chars.peek() == Some(&'"') => {
                        chars.next();
                        cell.push('"');
                    }
                    Some('"') => break,
                    Some(c) => cell.push(c),
                    None => return Err(SplitError::Quote(col)),
                }
            }
            while chars.peek().is_some_and(|c| *c == ' ' || *c == '\t') {
                chars.next();
            }
            match chars.next() {
                None => {
                    store(&mut cells, &mut total, keep, cell)?;
                    return Ok((cells, total));
                }
                Some(',') => store(&mut cells, &mut total, keep, cell)?,
                Some(_) => return Err(SplitError::Quote(col)),
            }
        } else {
            loop {
                match chars.next() {
                    None => {
                        store(&mut cells, &mut total, keep, cell.trim().to_string())?;
                        return Ok((cells, total));
                    }
                    Some(',') => break,
                    Some(c) => cell.push(c),
                }
            }
            store(&mut cells, &mut total, keep, cell.trim().to_string())?;
        }
    }
}

fn units_name(units_m: f64) -> String {
    for (name, m) in [("m", 1.0), ("cm", 0.01), ("mm", 0.001), ("in", 0.0254), ("ft", 0.3048)] {
        if units_m == m {
            return name.to_string();
        }
    }
    format!("{units_m}")
}

/// Reads marker CSV text; `path_for_errors` only names the source in messages.
pub fn read_markers_csv_str(text: &str, units_m: f64, path_for_errors: &Path) -> Result<Recording, RecordingError> {
    let path = path_for_errors;
    let at = |line: usize, col: usize, msg: String| RecordingError::format(path, Location::LineColumn(line, col), msg);
    if !(units_m.is_finite() && units_m > 0.0) {
        return Err(RecordingError::format(path, Location::Whole, format!("units of {units_m} m are not positive")));
    }
    let lines = split_lines(text);
    let mut metadata = Vec::new();
    let mut header_line = None;
    let mut line_count = 0;
    for (i, line) in lines.clone().enumerate() {
        line_count = i + 1;
        let t = line.trim();
        if t.is_empty() {
            continue;
        }
        if let Some(comment) = t.strip_prefix('#') {
            if let Some((k, v)) = comment.split_once('=') {
                metadata.push((k.trim().to_string(), v.trim().to_string(), i + 1));
            }
            continue;
        }
        header_line = Some(i);
        break;
    }
    let Some(h) = header_line else {
        return Err(RecordingError::format(
            path,
            Location::Line(line_count.max(1)),
            "no header line (frame,time_s,...)",
        ));
    };
    let hn = h + 1;
    // The columns of every sensor the header may name: a header beyond them is refused before its
    // per-column tables are built.
    let max_columns = 2 + 7 * MAX_SENSORS;
    let header = match split_csv(lines.clone().nth(h).unwrap_or(""), max_columns) {
        Ok((cells, _)) => cells,
        Err(SplitError::Quote(c)) => return Err(at(hn, c, "malformed quoted cell".into())),
        Err(SplitError::TooMany(c)) => {
            return Err(at(
                hn,
                c,
                format!("more than {max_columns} columns ({MAX_SENSORS} sensors, the most a recording may hold)"),
            ))
        }
    };
    for (col, want) in [(0, "frame"), (1, "time_s")] {
        let got = header.get(col).map(String::as_str).unwrap_or("");
        if !got.eq_ignore_ascii_case(want) {
            return Err(at(hn, col + 1, format!("header cell '{got}', expected '{want}'")));
        }
    }

    // Columns: which sensor and component each one holds.
    let mut names: Vec<String> = Vec::new();
    let mut slots: Vec<[Option<usize>; 7]> = Vec::new(); // column of each component, per sensor
    let mut columns: Vec<(usize, usize)> = Vec::new(); // (sensor, component) per column from 3
    for (i, cell) in header.iter().enumerate().skip(2) {
        let col = i + 1;
        let lower = cell.to_ascii_lowercase();
        let Some(k) = SUFFIXES.iter().position(|s| lower.ends_with(s)) else {
            return Err(at(hn, col, format!("column '{cell}' does not end in _x, _y, _z, _qw, _qx, _qy or _qz")));
        };
        let name = cell.get(..cell.len() - SUFFIXES[k].len()).unwrap_or("");
        if name.is_empty() {
            return Err(at(hn, col, format!("column '{cell}' has no sensor name")));
        }
        let comp = COMPONENT[k];
        let sensor = match names.iter().position(|n| n == name) {
            Some(s) => s,
            None => {
                names.push(name.to_string());
                slots.push([None; 7]);
                names.len() - 1
            }
        };
        let Some(slot) = slots.get_mut(sensor).and_then(|s| s.get_mut(comp)) else { continue };
        if slot.is_some() {
            return Err(at(hn, col, format!("column '{cell}' repeats an earlier column")));
        }
        *slot = Some(col);
        columns.push((sensor, comp));
    }
    let mut has_q = Vec::with_capacity(names.len());
    for (name, s) in names.iter().zip(&slots) {
        let first_col = s.iter().flatten().min().copied().unwrap_or(3);
        if s[..3].iter().any(Option::is_none) {
            return Err(at(hn, first_col, format!("sensor '{name}' lacks one of {name}_x, {name}_y, {name}_z")));
        }
        let q = s[3..].iter().filter(|c| c.is_some()).count();
        if q != 0 && q != 4 {
            return Err(at(hn, first_col, format!("sensor '{name}' has {q} of the 4 quaternion columns")));
        }
        has_q.push(q == 4);
    }

    // Rows.
    let width = header.len();
    let n_sensors = names.len();
    let is_row = |line: &str| {
        let t = line.trim();
        !(t.is_empty() || t.starts_with('#'))
    };
    let data_lines = || lines.clone().enumerate().skip(h + 1).filter(|(_, l)| is_row(l));
    // Every row that may be one is counted against the sample budget and reserved at once.
    let candidate_rows = data_lines().count();
    check_sample_budget(path, Location::Line(hn), text.len(), candidate_rows, n_sensors)?;
    let mut rec = Recording::new(names, 0, 0.0);
    rec.reserve_frames(candidate_rows);
    let mut times: Vec<f64> = Vec::with_capacity(candidate_rows);
    let mut values = vec![[None::<f64>; 7]; n_sensors];
    let mut row = Vec::with_capacity(n_sensors);
    let (mut partial, mut partial_line) = (0usize, 0usize);
    let mut implausible = Implausible::default();
    for (i, line) in data_lines() {
        let n = i + 1;
        let cells = match split_csv(line, width) {
            Ok((cells, _)) => cells,
            Err(SplitError::Quote(c)) => return Err(at(n, c, "malformed quoted cell".into())),
            Err(SplitError::TooMany(c)) => return Err(at(n, c, format!("cell beyond the {width} header columns"))),
        };
        if cells.len() < width {
            return Err(at(n, cells.len() + 1, format!("row has {} cells, the header {width}", cells.len())));
        }
        let number = |col: usize| -> Result<Option<f64>, RecordingError> {
            let cell = cells.get(col - 1).map(String::as_str).unwrap_or("");
            if cell.is_empty() || cell.eq_ignore_ascii_case("nan") {
                return Ok(None);
            }
            cell.parse::<f64>()
                .map(|v| Some(v).filter(|v| v.is_finite()))
                .map_err(|_| at(n, col, format!("'{cell}' is not a number")))
        };
        let frame = match number(1)? {
            Some(f) if f.fract() == 0.0 && f.abs() < 1e15 => f as i64,
            _ => return Err(at(n, 1, "frame is not a whole number".into())),
        };
        let time = number(2)?.ok_or_else(|| at(n, 2, "time_s is not a number".into()))?;
        if times.is_empty() {
            rec.first_frame = frame;
        }
        if times.last().is_some_and(|&last| time <= last) {
            return Err(at(n, 2, "time_s does not increase".into()));
        }
        times.push(time);
        for v in values.iter_mut() {
            *v = [None; 7];
        }
        for (j, &(sensor, comp)) in columns.iter().enumerate() {
            let v = number(j + 3)?;
            if let Some(slot) = values.get_mut(sensor).and_then(|s| s.get_mut(comp)) {
                *slot = v;
            }
        }
        row.clear();
        for (s, v) in values.iter().enumerate() {
            let mut sample = match v[..3] {
                [Some(x), Some(y), Some(z)] => {
                    let column = slots.get(s).and_then(|c| c[0]).unwrap_or(1);
                    implausible.check(Sample::at(DVec3::new(x, y, z) * units_m), || Location::LineColumn(n, column))
                }
                [None, None, None] => Sample::MISSING,
                _ => {
                    partial += 1;
                    if partial_line == 0 {
                        partial_line = n;
                    }
                    Sample::MISSING
                }
            };
            if has_q.get(s).copied().unwrap_or(false) {
                match v[3..] {
                    [Some(w), Some(x), Some(y), Some(z)] => {
                        let q = DQuat::from_xyzw(x, y, z, w);
                        let norm = q.length();
                        if !(norm.is_finite() && norm > 1e-9) {
                            let col = slots.get(s).and_then(|c| c[3]).unwrap_or(1);
                            return Err(at(n, col, "quaternion of zero length".into()));
                        }
                        // Unit quaternions are kept bit for bit; others are normalised.
                        sample.orientation = Some(if (norm - 1.0).abs() > 1e-12 { q / norm } else { q });
                    }
                    [None, None, None, None] => {}
                    _ => {
                        partial += 1;
                        if partial_line == 0 {
                            partial_line = n;
                        }
                    }
                }
            }
            row.push(sample);
        }
        rec.push_frame(&row);
    }

    let mut warnings = Vec::new();
    if partial > 0 {
        warnings.push(format!("line {partial_line}: {partial} sample(s) only partly filled; read as missing"));
    }
    warnings.extend(implausible.warning());
    let mut rate = None;
    for (k, v, line) in &metadata {
        match k.as_str() {
            "rate_hz" => match v.parse::<f64>() {
                Ok(r) if r.is_finite() && r > 0.0 => rate = Some(r),
                _ => return Err(at(*line, 1, format!("rate_hz '{v}' is not a positive number"))),
            },
            "up" => {
                rec.up = parse_up_axis(v).ok_or_else(|| at(*line, 1, format!("up '{v}' is not X, Y or Z")))?;
            }
            _ => {
                rec.metadata.insert(k.clone(), v.clone());
            }
        }
    }
    // Rate from time_s: the median step, robust to a few dropped frames, which are reported.
    let mut steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let median = steps.get(steps.len() / 2).copied();
    drop(steps);
    if let Some(dt) = median {
        let tol = dt * 0.01 + 1e-9;
        if let Some(k) = times.windows(2).position(|w| ((w[1] - w[0]) - dt).abs() > tol) {
            // The line of row k + 1, found again rather than stored for every row.
            let line = data_lines().nth(k + 1).map_or(0, |(i, _)| i + 1);
            warnings.push(format!("line {line}: irregular time step ({} s against {dt} s)", times[k + 1] - times[k]));
        }
    }
    rec.rate_hz = match (rate, median) {
        (Some(r), _) => r,
        (None, Some(dt)) => 1.0 / dt,
        (None, None) => {
            return Err(RecordingError::format(
                path,
                Location::Line(hn),
                "cannot tell the rate: fewer than two rows and no '# rate_hz=' line",
            ))
        }
    };
    rec.source_units = units_name(units_m);
    rec.metadata.insert("format".into(), "csv".into());
    if !warnings.is_empty() {
        rec.metadata.insert("warnings".into(), warnings.join("\n"));
    }
    Ok(rec)
}

fn quoted(name: &str) -> String {
    if name.contains([',', '"', '\n', '\r']) || name.trim() != name {
        format!("\"{}\"", name.replace('"', "\"\""))
    } else {
        name.to_string()
    }
}

/// The text [`write_markers_csv`] writes.
pub fn encode_markers_csv(rec: &Recording) -> String {
    let n = rec.sensor_count();
    let frames = rec.frame_count();
    let has_q: Vec<bool> = (0..n).map(|s| (0..frames).any(|f| rec.sample(f, s).orientation.is_some())).collect();
    let mut out = String::new();
    let up = match rec.up {
        UpAxis::X => "X",
        UpAxis::Y => "Y",
        UpAxis::Z => "Z",
    };
    // Writing to a String cannot fail; the results are ignored.
    let _ = writeln!(out, "# rate_hz={}\n# up={up}", rec.rate_hz);
    out.push_str("frame,time_s");
    for (name, q) in rec.sensor_names.iter().zip(&has_q) {
        for suffix in ["_x", "_y", "_z"] {
            let _ = write!(out, ",{}", quoted(&format!("{name}{suffix}")));
        }
        if *q {
            for suffix in ["_qw", "_qx", "_qy", "_qz"] {
                let _ = write!(out, ",{}", quoted(&format!("{name}{suffix}")));
            }
        }
    }
    out.push('\n');
    for f in 0..frames {
        let _ = write!(out, "{},{}", rec.first_frame + f as i64, rec.time_s(f));
        for (s, q) in rec.frame(f).iter().zip(&has_q) {
            if s.valid && s.position.is_finite() {
                let _ = write!(out, ",{},{},{}", s.position.x, s.position.y, s.position.z);
            } else {
                out.push_str(",,,");
            }
            if *q {
                match s.orientation.filter(|o| o.is_finite()) {
                    Some(o) => {
                        let _ = write!(out, ",{},{},{},{}", o.w, o.x, o.y, o.z);
                    }
                    None => out.push_str(",,,,"),
                }
            }
        }
        out.push('\n');
    }
    out
}

/// Writes a recording as marker CSV, in metres, with `# rate_hz` and `# up` lines.
pub fn write_markers_csv(path: &Path, rec: &Recording) -> Result<(), RecordingError> {
    std::fs::write(path, encode_markers_csv(rec)).map_err(|e| RecordingError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: &str = "m.csv";

    #[test]
    fn splits_quotes() {
        let split = |line: &str, keep: usize| match split_csv(line, keep) {
            Ok((cells, total)) => Ok((cells, total)),
            Err(SplitError::Quote(c)) => Err(format!("quote at {c}")),
            Err(SplitError::TooMany(c)) => Err(format!("too many at {c}")),
        };
        assert_eq!(
            split("a, \"b,c\" ,\"d\"\"e\",", 9),
            Ok((vec!["a".into(), "b,c".into(), "d\"e".into(), String::new()], 4))
        );
        assert_eq!(split("\"open", 9), Err("quote at 1".into()));
        assert_eq!(split("a,\"b\"x", 9), Err("quote at 2".into()));
        // Blank cells beyond `keep` are counted, not kept; a non-blank one is refused.
        assert_eq!(split("a,b,,,", 2), Ok((vec!["a".into(), "b".into()], 5)));
        assert_eq!(split("a,b,,x", 2), Err("too many at 4".into()));
    }

    #[test]
    fn orientations_and_missing_round_trip() {
        let mut rec = Recording::new(vec!["m,1".into(), "imu".into()], 0, 60.0);
        rec.first_frame = 3;
        rec.up = UpAxis::Y;
        let q = DQuat::from_rotation_y(0.3);
        rec.push_frame(&[
            Sample::at(DVec3::new(0.1, 0.2, 0.3)),
            Sample { position: DVec3::ZERO, orientation: Some(q), valid: false },
        ]);
        rec.push_frame(&[Sample::MISSING, Sample { position: DVec3::ONE, orientation: None, valid: true }]);
        let text = encode_markers_csv(&rec);
        let back = read_markers_csv_str(&text, 1.0, Path::new(P)).unwrap();
        assert_eq!(back.sensor_names, rec.sensor_names);
        assert_eq!((back.first_frame, back.rate_hz, back.up), (3, 60.0, UpAxis::Y));
        for f in 0..2 {
            for s in 0..2 {
                assert_eq!(back.sample(f, s), rec.sample(f, s), "{f} {s}");
            }
        }
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = |t: &str| read_markers_csv_str(t, 1.0, Path::new(P)).unwrap_err().to_string();
        assert!(e("frame,time,a_x\n").contains("line 1, column 2"));
        assert!(e("frame,time_s,a_x,a_y\n").contains("line 1, column 3"));
        assert!(e("frame,time_s,a_w\n").contains("line 1, column 3"));
        assert!(e("frame,time_s,a_x,a_y,a_z\n1,0,1,2,x\n2,1,1,2,3\n").contains("line 2, column 5"));
        assert!(e("frame,time_s,a_x,a_y,a_z\n1,0,1,2\n").contains("line 2, column 5"));
        assert!(e("frame,time_s,a_x,a_y,a_z\n1,0,1,2,3\n").contains("rate"));
        assert!(e("frame,time_s,a_x,a_y,a_z\n1,0,1,2,3\n2,0,1,2,3\n").contains("line 3, column 2"));
    }

    #[test]
    fn units_and_rate() {
        let t = "# subject=x\nframe,time_s,a_x,a_y,a_z\n1,0,1000,0,0\n2,0.01,,,\n3,0.02,1,2,\n";
        let rec = read_markers_csv_str(t, 0.001, Path::new(P)).unwrap();
        assert_eq!(rec.sample(0, 0).position.x, 1.0);
        assert!((rec.rate_hz - 100.0).abs() < 1e-9);
        assert_eq!(rec.source_units, "mm");
        assert_eq!(rec.metadata["subject"], "x");
        assert!(rec.metadata["warnings"].contains("line 5"));
    }
}
