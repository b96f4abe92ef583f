//! TRC: the tab-separated marker format of Motion Analysis, read and written by OpenSim.
//!
//! # Layout
//!
//! ```text
//! PathFileType  4  (X/Y/Z)  walk.trc                                   line 1
//! DataRate CameraRate NumFrames NumMarkers Units OrigDataRate ...      line 2: keys
//! 60.00    60.00      151       41         mm    60.00 ...             line 3: values
//! Frame#   Time  R.ASIS  <blank> <blank>  L.ASIS ...                   line 4: a name every 3rd cell
//!                X1      Y1      Z1       X2 ...                       line 5: coordinate labels
//!                                                                      line 6: usually blank
//! 1        0.000 617.2   1055.2  170.7    639.6 ...                    data rows
//! ```
//!
//! Keys are matched by name, not position. Cells are separated by tabs (then blank cells are
//! missing samples) or, in files without tabs, by runs of spaces. Lines may end in CRLF. A sample is
//! missing when its cells are blank or `NaN`. Lengths are in `Units` (mm, cm, m) and are converted to
//! metres. The format has no field for the axis convention: primo's writer adds a cell `up=X|Y|Z`
//! to line 1, after the file name (the one place other readers skip), and the reader takes
//! [`Recording::up`] from it; files without it are Y up, the convention of OpenSim and of the Motion
//! Analysis files this format comes from. Coordinates beyond [`super::MAX_COORDINATE_M`] are missing
//! samples, with a warning.
//!
//! # Memory
//!
//! A short row costs as much memory as a full one (its absent markers are missing samples), so the
//! reader counts the rows before reading them and refuses a file whose samples would exceed
//! [`super::SAMPLE_BUDGET_PER_FILE_BYTE`] bytes per byte of the file (plus a fixed slack), and a
//! name row of more than [`super::MAX_SENSORS`] markers. Rows are walked cell by cell, never
//! collected, so a long line costs nothing beyond its samples.
//!
//! # Irregular files: the policy
//!
//! The name row is the authority on the markers: the header's `NumMarkers` and `NumFrames`, and the
//! coordinate row, are only checked against it. With the default [`TrcPolicy::Repair`], a file
//! whose rows do not match the name row is read anyway, and each kind of repair is described once,
//! with its count and first line, in `metadata["warnings"]`:
//!
//! - header counts (`NumMarkers`, `NumFrames`) that disagree with the name row or the rows: the
//!   file's content wins;
//! - rows shorter than the name row: the absent markers are missing samples;
//! - rows with non-blank cells beyond the last named marker (unnamed trajectories): those cells are
//!   ignored, since no name can be given to them;
//! - a marker with only one or two of its three coordinates: a missing sample;
//! - frame numbers that do not increase by one: kept as read (samples stay in row order).
//!
//! What cannot be repaired without guessing is an error naming the line (and column): a cell that is
//! neither blank, `NaN` nor a number, a frame or time cell that is not a number, unknown units, a
//! missing header line. [`TrcPolicy::Strict`] turns every repair above into an error at the first
//! line concerned.
//!
//! `btk_Gait_malformed.trc` (header: 66 markers; name row: 33; rows up to 105 markers wide) is read
//! with [`TrcPolicy::Repair`] as 33 markers over 487 frames with two warnings (the marker count and
//! the ignored extra cells), and rejected by [`TrcPolicy::Strict`] at line 3.
//!
//! ```
//! use primo::recordings::trc::read_trc_str;
//! use std::path::Path;
//!
//! let text = "PathFileType\t4\t(X/Y/Z)\tx.trc\n\
//!             DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n\
//!             100\t100\t2\t1\tmm\n\
//!             Frame#\tTime\tHEAD\t\t\n\
//!             \t\tX1\tY1\tZ1\n\
//!             \n\
//!             1\t0.00\t10\t20\t1700\n\
//!             2\t0.01\t\t\t\n";
//! let rec = read_trc_str(text, Path::new("x.trc")).unwrap();
//! assert_eq!(rec.sensor_names, ["HEAD"]);
//! assert!((rec.sample(0, 0).position.z - 1.7).abs() < 1e-12);
//! assert!(!rec.sample(1, 0).valid);
//! ```

use super::{
    check_sample_budget, parse_units, parse_up_axis, up_axis_name, Implausible, Location, Recording, RecordingError,
    Sample, MAX_SENSORS,
};
use crate::skeleton::UpAxis;
use glam::DVec3;
use std::fmt::Write as _;
use std::path::Path;

/// What to do with a file whose rows or header disagree with its name row (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TrcPolicy {
    /// Read what can be read unambiguously, and say what was repaired in `metadata["warnings"]`.
    #[default]
    Repair,
    /// Any inconsistency is an error naming its line.
    Strict,
}

/// Reads a TRC file (repairing irregular rows, see the module docs).
pub fn read_trc(path: &Path) -> Result<Recording, RecordingError> {
    read_trc_with(path, TrcPolicy::Repair)
}

pub fn read_trc_with(path: &Path, policy: TrcPolicy) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::io(path, e))?;
    read_trc_str_with(&text_of(bytes), path, policy)
}

/// Reads TRC text; `path_for_errors` only names the source in messages.
pub fn read_trc_str(text: &str, path_for_errors: &Path) -> Result<Recording, RecordingError> {
    read_trc_str_with(text, path_for_errors, TrcPolicy::Repair)
}

/// UTF-8 when it is, else Latin-1 (older Windows tools write marker names in a code page). Takes
/// the bytes so that a UTF-8 file is not copied.
pub(crate) fn text_of(bytes: Vec<u8>) -> String {
    match String::from_utf8(bytes) {
        Ok(s) => s,
        Err(e) => e.into_bytes().iter().map(|&b| char::from(b)).collect(),
    }
}

/// Lines without their terminators: LF, CRLF, or lone CR for files that use only CR. An iterator,
/// not a vector: a file of line breaks would otherwise cost 16 bytes of memory per byte.
pub(crate) fn split_lines(text: &str) -> impl Iterator<Item = &str> + Clone {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let separator = if text.contains('\n') { '\n' } else { '\r' };
    text.split(separator).map(|l| l.strip_suffix('\r').unwrap_or(l))
}

/// Repairs seen so far; in strict mode the first one is an error.
struct Issues<'a> {
    path: &'a Path,
    strict: bool,
    warnings: Vec<String>,
}

impl Issues<'_> {
    fn raise(&mut self, location: Location, message: String) -> Result<(), RecordingError> {
        if self.strict {
            Err(RecordingError::format(self.path, location, message))
        } else {
            self.warnings.push(format!("{location}: {message}"));
            Ok(())
        }
    }
}

/// A repair seen on many rows, reported once.
#[derive(Default)]
struct RowIssue {
    rows: usize,
    first_line: usize,
    worst: usize,
}

impl RowIssue {
    fn note(&mut self, line: usize, amount: usize) {
        if self.rows == 0 {
            self.first_line = line;
        }
        self.rows += 1;
        self.worst = self.worst.max(amount);
    }
}

/// Tab-separated cells, trimmed (blank cells kept), or whitespace-separated ones in files without
/// tabs. Rows are walked cell by cell rather than collected, so that a long row costs no memory.
fn cells_of(line: &str, tabbed: bool) -> Box<dyn Iterator<Item = &str> + '_> {
    if tabbed {
        Box::new(line.split('\t').map(str::trim))
    } else {
        Box::new(line.split_whitespace())
    }
}

/// The cells of a header line, collected: refused beyond `max` cells, before anything is allocated
/// for them.
fn header_cells<'a>(
    line: &'a str,
    tabbed: bool,
    max: usize,
    n: usize,
    path: &Path,
) -> Result<Vec<&'a str>, RecordingError> {
    let count = cells_of(line, tabbed).count();
    if count > max {
        return Err(RecordingError::format(
            path,
            Location::Line(n),
            format!("{count} cells, more than the {max} this header line may hold (a recording holds at most {MAX_SENSORS} markers)"),
        ));
    }
    Ok(cells_of(line, tabbed).collect())
}

/// The up axis primo's writer records on line 1, after the file name, as a cell `up=X|Y|Z`; `None`
/// when the line has none. Line 1 is where such a field costs other readers nothing: OpenSim keeps
/// the line whole and checks only its first word, while line 2 must hold exactly the eight keys of
/// the format there, and a line added before the names would shift every row.
fn up_of_first_line(cells: &[&str], path: &Path) -> Result<Option<UpAxis>, RecordingError> {
    for (i, cell) in cells.iter().enumerate().skip(4) {
        let Some((key, value)) = cell.split_once('=') else { continue };
        if key.trim().eq_ignore_ascii_case("up") {
            return parse_up_axis(value).map(Some).ok_or_else(|| {
                RecordingError::format(path, Location::LineColumn(1, i + 1), format!("up '{value}' is not X, Y or Z"))
            });
        }
    }
    Ok(None)
}

fn parse_cell(cell: &str) -> Option<Result<f64, ()>> {
    let c = cell.trim();
    if c.is_empty() || c.eq_ignore_ascii_case("nan") || c.eq_ignore_ascii_case("-nan") {
        return None;
    }
    Some(c.parse::<f64>().map_err(|_| ()))
}

/// Reads TRC text with the given policy.
pub fn read_trc_str_with(text: &str, path: &Path, policy: TrcPolicy) -> Result<Recording, RecordingError> {
    let lines = split_lines(text);
    let tabbed = lines.clone().take(5).any(|l| l.contains('\t'));
    let line_at = |n: usize, what: &str| -> Result<&str, RecordingError> {
        lines.clone().nth(n - 1).ok_or_else(|| {
            RecordingError::format(path, Location::Line(n), format!("file ends before the {what} (line {n})"))
        })
    };
    let mut issues = Issues { path, strict: policy == TrcPolicy::Strict, warnings: Vec::new() };
    // Header lines other than the name row have a few cells; 64 leaves room for any exporter's.
    const FEW: usize = 64;

    // Line 1.
    let first = header_cells(line_at(1, "PathFileType line")?, tabbed, FEW, 1, path)?;
    if !first.first().is_some_and(|c| c.to_ascii_lowercase().starts_with("pathfiletype")) {
        return Err(RecordingError::format(path, Location::Line(1), "not a TRC file: expected 'PathFileType'"));
    }
    let up = up_of_first_line(&first, path)?;
    // Lines 2 and 3: keys and values.
    let keys = header_cells(line_at(2, "header keys")?, tabbed, FEW, 2, path)?;
    let values = header_cells(line_at(3, "header values")?, tabbed, FEW, 3, path)?;
    let header = |key: &str| -> Option<(usize, &str)> {
        let i = keys.iter().position(|k| k.eq_ignore_ascii_case(key))?;
        values.get(i).map(|v| (i + 1, *v)).filter(|(_, v)| !v.is_empty())
    };
    let header_count = |key: &str| header(key).and_then(|(_, v)| v.parse::<f64>().ok()).filter(|v| *v >= 0.0);

    let (units_m, units) = match header("Units") {
        Some((col, u)) => match parse_units(u) {
            Some(m) => (m, u.to_string()),
            None => {
                return Err(RecordingError::format(
                    path,
                    Location::LineColumn(3, col),
                    format!("units '{u}' not understood (use mm, cm or m)"),
                ))
            }
        },
        None => {
            issues.raise(Location::Line(3), "no Units in the header; assuming mm".into())?;
            (0.001, "mm".to_string())
        }
    };

    // Line 4: names, one every third cell after Frame# and Time.
    let name_cells = header_cells(line_at(4, "marker name row")?, tabbed, 2 + 3 * MAX_SENSORS + 2, 4, path)?;
    if !name_cells.first().is_some_and(|c| c.to_ascii_lowercase().starts_with("frame")) {
        return Err(RecordingError::format(
            path,
            Location::Line(4),
            "expected the marker name row ('Frame#', 'Time', names)",
        ));
    }
    let after: &[&str] = name_cells.get(2..).unwrap_or(&[]);
    let regular = after.iter().enumerate().all(|(i, c)| c.is_empty() || i % 3 == 0);
    let mut names: Vec<String> = if regular {
        after.iter().step_by(3).map(|s| s.to_string()).collect()
    } else {
        if tabbed {
            issues
                .raise(Location::Line(4), "marker names are not in every third cell; reading them in order".into())?;
        }
        after.iter().filter(|c| !c.is_empty()).map(|s| s.to_string()).collect()
    };
    while names.last().is_some_and(|n| n.is_empty()) {
        names.pop();
    }
    let unnamed: Vec<usize> = names.iter().enumerate().filter(|(_, n)| n.is_empty()).map(|(i, _)| i).collect();
    if !unnamed.is_empty() {
        issues.raise(Location::Line(4), format!("{} marker(s) have no name; named MarkerN", unnamed.len()))?;
        for i in unnamed {
            if let Some(n) = names.get_mut(i) {
                *n = format!("Marker{}", i + 1);
            }
        }
    }
    let m = names.len();
    if m > MAX_SENSORS {
        return Err(RecordingError::format(
            path,
            Location::Line(4),
            format!("{m} marker names: more than the {MAX_SENSORS} a recording may hold"),
        ));
    }

    if let Some(h) = header_count("NumMarkers") {
        if h != m as f64 {
            issues.raise(
                Location::Line(3),
                format!("header says NumMarkers {h}, but the name row (line 4) names {m}; reading {m} markers"),
            )?;
        }
    }

    // Line 5: coordinate labels (X1 Y1 Z1 ...), when present.
    let mut data_from = 5;
    if let Some(l5) = lines.clone().nth(4) {
        let mut labels = cells_of(l5, tabbed).filter(|s| !s.is_empty()).peekable();
        if labels.peek().is_some_and(|s| s.starts_with(['X', 'x'])) {
            data_from = 6;
            let count = labels.count();
            if count != 3 * m {
                issues.raise(
                    Location::Line(5),
                    format!("coordinate row labels {count} columns, the name row {m} markers"),
                )?;
            }
        }
    }

    // Data rows: the samples of every row that may be one are counted against the budget and
    // reserved at once (a short row costs as much memory as a full one).
    let data_lines = || lines.clone().enumerate().skip(data_from - 1);
    let candidate_rows = data_lines().filter(|(_, l)| !l.trim().is_empty()).count();
    check_sample_budget(path, Location::Line(4), text.len(), candidate_rows, m)?;
    let rate_header = header("DataRate").and_then(|(_, v)| v.parse::<f64>().ok()).filter(|r| r.is_finite() && *r > 0.0);
    let mut rec = Recording::new(names, 0, 0.0);
    rec.reserve_frames(candidate_rows);
    let mut row = Vec::with_capacity(m);
    // The times are needed only to find the rate when the header has none.
    let mut times = Vec::with_capacity(if rate_header.is_none() { candidate_rows } else { 0 });
    let mut rows = 0usize;
    let mut implausible = Implausible::default();
    let (mut short, mut extra, mut partial, mut jumps) =
        (RowIssue::default(), RowIssue::default(), RowIssue::default(), RowIssue::default());
    let mut prev_frame: Option<i64> = None;
    for (idx, line) in data_lines() {
        let n = idx + 1;
        if line.trim().is_empty() {
            continue;
        }
        let cell_count = cells_of(line, tabbed).count();
        let mut c = cells_of(line, tabbed);
        let number = |cell: Option<&str>, col: usize, what: &str| -> Result<f64, RecordingError> {
            let cell = cell.unwrap_or("");
            match parse_cell(cell) {
                Some(Ok(v)) if v.is_finite() => Ok(v),
                _ => Err(RecordingError::format(
                    path,
                    Location::LineColumn(n, col + 1),
                    format!("{what} '{cell}' is not a number"),
                )),
            }
        };
        let frame_f = number(c.next(), 0, "frame number")?;
        if frame_f.fract() != 0.0 || frame_f.abs() > 1e15 {
            return Err(RecordingError::format(
                path,
                Location::LineColumn(n, 1),
                format!("frame number '{frame_f}' is not a whole number"),
            ));
        }
        let frame = frame_f as i64;
        let time = number(c.next(), 1, "time")?;
        if rate_header.is_none() {
            times.push(time);
        }
        rows += 1;
        if let Some(p) = prev_frame.filter(|&p| p.checked_add(1) != Some(frame)) {
            if issues.strict {
                issues.raise(Location::Line(n), format!("frame {frame} follows frame {p}"))?;
            }
            jumps.note(n, 0);
        }
        if prev_frame.is_none() {
            rec.first_frame = frame;
        }
        prev_frame = Some(frame);

        let width = 2 + 3 * m;
        if cell_count < width {
            let absent = (width - cell_count).div_ceil(3);
            if issues.strict {
                issues.raise(Location::Line(n), format!("row has {cell_count} cells, the name row needs {width}"))?;
            }
            short.note(n, absent);
        }
        let beyond = cells_of(line, tabbed).skip(width).filter(|s| !s.is_empty()).count();
        if beyond > 0 {
            if issues.strict {
                issues.raise(
                    Location::LineColumn(n, width + 1),
                    format!("row has {beyond} non-blank cells beyond the {m} named markers"),
                )?;
            }
            extra.note(n, cell_count - width);
        }
        row.clear();
        for k in 0..m {
            let mut xyz = [None; 3];
            for (j, v) in xyz.iter_mut().enumerate() {
                let col = 2 + 3 * k + j;
                let cell = c.next().unwrap_or("");
                *v = match parse_cell(cell) {
                    None => None,
                    Some(Ok(x)) => Some(x).filter(|x| x.is_finite()),
                    Some(Err(())) => {
                        return Err(RecordingError::format(
                            path,
                            Location::LineColumn(n, col + 1),
                            format!("'{cell}' is not a number (marker {})", rec.sensor_names.get(k).map_or("", |s| s)),
                        ))
                    }
                };
            }
            row.push(match xyz {
                [Some(x), Some(y), Some(z)] => {
                    implausible.check(Sample::at(DVec3::new(x, y, z) * units_m), || Location::LineColumn(n, 3 + 3 * k))
                }
                [None, None, None] => Sample::MISSING,
                _ => {
                    if issues.strict {
                        issues.raise(
                            Location::LineColumn(n, 3 + 3 * k),
                            format!("marker {} has only some of its coordinates", k + 1),
                        )?;
                    }
                    partial.note(n, 1);
                    Sample::MISSING
                }
            });
        }
        rec.push_frame(&row);
    }

    // Repairs seen on rows, once each.
    if short.rows > 0 {
        issues.warnings.push(format!(
            "line {}: {} row(s) shorter than the name row (up to {} markers absent); absent markers are missing",
            short.first_line, short.rows, short.worst
        ));
    }
    if extra.rows > 0 {
        issues.warnings.push(format!(
            "line {}: {} row(s) have non-blank cells beyond the {m} named markers (up to {} extra cells, unnamed \
             trajectories); ignored",
            extra.first_line, extra.rows, extra.worst
        ));
    }
    if partial.rows > 0 {
        issues.warnings.push(format!(
            "line {}: {} sample(s) with only some coordinates; read as missing",
            partial.first_line, partial.rows
        ));
    }
    if jumps.rows > 0 {
        issues.warnings.push(format!(
            "line {}: frame numbers do not increase by one at {} row(s); samples kept in row order",
            jumps.first_line, jumps.rows
        ));
    }
    issues.warnings.extend(implausible.warning());
    if let Some(h) = header_count("NumFrames") {
        if h != rows as f64 {
            issues.raise(Location::Line(3), format!("header says NumFrames {h}, but the file has {rows} rows"))?;
        }
    }

    // Rate: DataRate, else the time column.
    let rate = match rate_header {
        Some(r) => r,
        None => {
            let mut steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 0.0).collect();
            steps.sort_by(f64::total_cmp);
            match steps.get(steps.len() / 2) {
                Some(&dt) if rows >= 2 => {
                    issues.raise(Location::Line(3), "no valid DataRate; rate taken from the Time column".into())?;
                    1.0 / dt
                }
                _ => return Err(RecordingError::format(path, Location::Line(3), "no valid DataRate in the header")),
            }
        }
    };
    if prev_frame.is_none() {
        rec.first_frame = header_count("OrigDataStartFrame").map_or(1, |f| f as i64);
    }

    rec.rate_hz = rate;
    rec.source_units = units;
    rec.up = up.unwrap_or(UpAxis::Y);
    rec.metadata.insert("format".into(), "trc".into());
    if let Some(name) = first.get(3).filter(|s| !s.is_empty()) {
        rec.metadata.insert("trc.file".into(), name.to_string());
    }
    if !issues.warnings.is_empty() {
        rec.metadata.insert("warnings".into(), issues.warnings.join("\n"));
    }
    Ok(rec)
}

/// Writes a TRC file: tab-separated, LF line ends, in the recording's source units when they are
/// m, cm or mm (else mm), missing samples as blank cells, the up axis as `up=` on line 1 (see the
/// module docs). Orientations are not representable and are dropped.
pub fn write_trc(path: &Path, rec: &Recording) -> Result<(), RecordingError> {
    let text = encode_trc(rec, path)?;
    std::fs::write(path, text).map_err(|e| RecordingError::io(path, e))
}

/// The text [`write_trc`] writes; `path` names the file in its first line and in errors.
pub fn encode_trc(rec: &Recording, path: &Path) -> Result<String, RecordingError> {
    if let Some(bad) = rec.sensor_names.iter().find(|n| n.contains(['\t', '\n', '\r']) || n.trim().is_empty()) {
        return Err(RecordingError::Unsupported {
            path: path.to_path_buf(),
            message: format!("marker name {bad:?} cannot be written to TRC (blank, or has a tab or line break)"),
        });
    }
    let (units, units_m, decimals) = match parse_units(&rec.source_units) {
        Some(1.0) => ("m", 1.0, 9),
        Some(0.01) => ("cm", 0.01, 7),
        _ => ("mm", 0.001, 6),
    };
    let frames = rec.frame_count();
    let m = rec.sensor_count();
    let file_name = path.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or_default();
    let rate = rec.rate_hz;
    let mut out = String::with_capacity(64 + frames * (16 + m * 3 * 14));
    let first = rec.first_frame;
    // Writing to a String cannot fail; the results are ignored.
    let _ = writeln!(out, "PathFileType\t4\t(X/Y/Z)\t{file_name}\tup={}", up_axis_name(rec.up));
    out.push_str(
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n",
    );
    let _ = writeln!(out, "{rate}\t{rate}\t{frames}\t{m}\t{units}\t{rate}\t{first}\t{frames}");
    out.push_str("Frame#\tTime");
    for name in &rec.sensor_names {
        let _ = write!(out, "\t{name}\t\t");
    }
    out.push_str("\n\t");
    for k in 1..=m {
        let _ = write!(out, "\tX{k}\tY{k}\tZ{k}");
    }
    out.push_str("\n\n");
    for f in 0..frames {
        let _ = write!(out, "{}\t{:.6}", first + f as i64, rec.time_s(f));
        for s in rec.frame(f) {
            if s.valid && s.position.is_finite() {
                let v = s.position / units_m;
                let _ = write!(out, "\t{:.*}\t{:.*}\t{:.*}", decimals, v.x, decimals, v.y, decimals, v.z);
            } else {
                out.push_str("\t\t\t");
            }
        }
        out.push('\n');
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: &str = "t.trc";

    fn text(rows: &[&str], markers: &str, header_markers: usize) -> String {
        let mut s = format!(
            "PathFileType\t4\t(X/Y/Z)\tt.trc\r\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\r\n\
             50\t50\t{}\t{header_markers}\tmm\r\nFrame#\tTime\t{markers}\r\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\r\n\r\n",
            rows.len()
        );
        for r in rows {
            s.push_str(r);
            s.push_str("\r\n");
        }
        s
    }

    #[test]
    fn reads_crlf_blank_and_nan() {
        let t = text(
            &["1\t0\t1\t2\t3\t4\t5\t6", "2\t0.02\tNaN\tNaN\tNaN\t\t\t", "3\t0.04\t1\t2\t3\t4\t5\t6"],
            "A\t\t\tB\t\t",
            2,
        );
        let rec = read_trc_str_with(&t, Path::new(P), TrcPolicy::Strict).unwrap();
        assert_eq!(rec.sensor_names, ["A", "B"]);
        assert_eq!(rec.frame_count(), 3);
        assert_eq!(rec.rate_hz, 50.0);
        assert_eq!(rec.total_gaps(), 2);
        assert!((rec.sample(2, 1).position - DVec3::new(0.004, 0.005, 0.006)).length() < 1e-15);
        assert!(!rec.metadata.contains_key("warnings"));
    }

    #[test]
    fn space_separated() {
        let t = "PathFileType 4 (X/Y/Z) s.trc\nDataRate CameraRate NumFrames NumMarkers Units\n10 10 1 1 m\n\
                 Frame# Time A\n X1 Y1 Z1\n1 0 1 2 3\n";
        let rec = read_trc_str_with(t, Path::new(P), TrcPolicy::Strict).unwrap();
        assert_eq!(rec.sample(0, 0).position, DVec3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn garbage_cell_names_line_and_column() {
        let t = text(&["1\t0\t1\t2\t3\t4\tabc\t6"], "A\t\t\tB\t\t", 2);
        let e = read_trc_str(&t, Path::new(P)).unwrap_err().to_string();
        assert!(e.contains("line 7, column 7") && e.contains("abc"), "{e}");
    }

    #[test]
    fn ragged_rows_repaired_or_rejected() {
        let t = text(
            &["1\t0\t1\t2\t3", "2\t0.02\t1\t2\t3\t4\t5\t6\t7\t8\t9", "3\t0.04\t1\t\t3\t4\t5\t6"],
            "A\t\t\tB\t\t",
            3,
        );
        let rec = read_trc_str(&t, Path::new(P)).unwrap();
        assert_eq!(rec.frame_count(), 3);
        assert!(!rec.sample(0, 1).valid && rec.sample(1, 1).valid && !rec.sample(2, 0).valid);
        let w = &rec.metadata["warnings"];
        assert!(
            w.contains("NumMarkers 3") && w.contains("shorter") && w.contains("beyond") && w.contains("some"),
            "{w}"
        );
        let e = read_trc_str_with(&t, Path::new(P), TrcPolicy::Strict).unwrap_err().to_string();
        assert!(e.contains("line 3"), "{e}");
    }

    #[test]
    fn round_trip_in_metres() {
        let mut rec = Recording::new(vec!["A".into(), "B C".into()], 0, 120.0);
        rec.source_units = "m".into();
        rec.first_frame = 5;
        rec.push_frame(&[Sample::at(DVec3::new(0.123456789, -1.0, 2.5)), Sample::MISSING]);
        rec.push_frame(&[Sample::MISSING, Sample::at(DVec3::new(1e-9, 0.0, -0.000000001))]);
        let t = encode_trc(&rec, Path::new(P)).unwrap();
        let back = read_trc_str_with(&t, Path::new(P), TrcPolicy::Strict).unwrap();
        assert_eq!(back.sensor_names, rec.sensor_names);
        assert_eq!((back.first_frame, back.rate_hz, back.source_units.as_str()), (5, 120.0, "m"));
        for f in 0..2 {
            for s in 0..2 {
                let (a, b) = (rec.sample(f, s), back.sample(f, s));
                assert_eq!(a.valid, b.valid);
                assert!((a.position - b.position).length() < 1e-9);
            }
        }
    }
}
