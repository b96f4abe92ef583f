//! Plots and the HTML report of a run, from the JSON report that `primo run --report` writes.
//!
//! - [`Report`] reads a report, finished or cut short by a crash (closed in memory, the file is left as
//!   it is), and computes the summary when the file has none.
//! - [`plot_report`] writes one figure, PNG or SVG by the output's extension: every constraint's
//!   residual over time on a log axis coloured by priority level (the point of strict priorities is
//!   that the high levels hold while the low ones give way, so the colours should separate into
//!   bands), the iterations and solve time per frame, and optionally chosen joint angles from the
//!   solved motion ([`JointAngles`], for example from the run's BVH).
//! - [`stick_figure_svg`] draws a posture as a stick figure, front or side view.
//! - [`html_report`] writes one self-contained page: summary tables, the figure as inline SVG and
//!   stick-figure snapshots of the first, worst and last frames.
//!
//! # Fonts
//!
//! Text in a PNG needs a TrueType font read at run time (see [`font`]; DejaVu Sans from Debian's
//! `fonts-dejavu-core`, or `$PRIMO_FONT`). Without one the PNG is still written, complete but without
//! any text, and a warning on standard error names the places searched and suggests `.svg` or
//! `PRIMO_FONT`; SVG output and the HTML report keep all their text, since the viewer draws it.

mod chart;
pub mod font;
mod html;
pub mod report;
pub mod stick;

pub use font::{ensure_font, FontStatus};
pub use html::{format_number, html_report, html_report_string, html_report_with};
pub use report::{ConstraintRecord, FrameRecord, LevelSummary, Report, RunSummary};
pub use stick::{stick_figure_svg, stick_figure_svg_with, StickStyle, View, ViewBounds};

use crate::posture::Posture;
use crate::skeleton::{DofKind, Skeleton};
use anyhow::Context;
use plotters::prelude::*;
use std::path::Path;

/// Joint angles to plot in the third panel: a solved motion (for example read from the run's BVH with
/// [`crate::recordings::bvh::read_bvh`]) and the joints to show.
#[derive(Debug, Clone)]
pub struct JointAngles {
    pub skeleton: Skeleton,
    /// One posture per report frame, in the report's order (posture `i` goes with frame `i`).
    pub postures: Vec<Posture>,
    /// Joint names (or aliases); empty: the six rotational degrees of freedom that move the most.
    pub joints: Vec<String>,
}

/// How [`plot_report`] draws.
#[derive(Debug, Clone)]
pub struct PlotOptions {
    /// Image width in pixels (SVG: user units), 400 to 16384.
    pub width: u32,
    /// Image height, 300 to 16384; `None`: 960, or 1300 with the joint-angle panel.
    pub height: Option<u32>,
    /// Keep only the constraints whose name contains one of these words (case-insensitive); empty: all.
    pub constraints: Vec<String>,
    /// Figure title; `None`: "primo run report: FILE".
    pub title: Option<String>,
    /// Joint angles for a third panel.
    pub angles: Option<JointAngles>,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions { width: 1400, height: None, constraints: Vec::new(), title: None, angles: None }
    }
}

/// The colour of a priority level in every plot (Okabe and Ito's palette, which stays distinct for
/// the common kinds of colour blindness): level 1 blue, 2 vermilion, 3 bluish green, 4 reddish purple,
/// 5 orange, 6 sky blue, 7 yellow, 8 grey, then again from blue.
pub fn level_color(level: u32) -> (u8, u8, u8) {
    const PALETTE: [(u8, u8, u8); 8] = [
        (0, 114, 178),
        (213, 94, 0),
        (0, 158, 115),
        (204, 121, 167),
        (230, 159, 0),
        (86, 180, 233),
        (240, 228, 66),
        (110, 110, 110),
    ];
    PALETTE[(level.max(1) as usize - 1) % PALETTE.len()]
}

/// `#rrggbb` of [`level_color`].
pub fn level_color_hex(level: u32) -> String {
    let (r, g, b) = level_color(level);
    format!("#{r:02x}{g:02x}{b:02x}")
}

/// Writes the report figure to `out`: PNG for `.png`, SVG for `.svg` (see the module docs).
pub fn plot_report(report: &Report, out: &Path, options: &PlotOptions) -> anyhow::Result<()> {
    let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if ext != "png" && ext != "svg" {
        anyhow::bail!("{}: unknown plot format '.{ext}' (use .png or .svg)", out.display());
    }
    let fig = chart::figure(report, options)?;
    let size = figure_size(&fig, options);
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating folder {}", dir.display()))?;
    }
    let context = || format!("writing plot {}", out.display());
    if ext == "png" {
        let text = match ensure_font() {
            FontStatus::Registered(_) => true,
            FontStatus::Missing(why) => {
                eprintln!("warning: {why}. {} is written without any text; a .svg output keeps it.", out.display());
                false
            }
        };
        let root = BitMapBackend::new(out, size).into_drawing_area();
        chart::draw(&root, &fig, text, true).with_context(context)?;
    } else {
        // SVG text is drawn by the viewer; the font, when there is one, only serves plotters' layout.
        let _ = ensure_font();
        let root = SVGBackend::new(out, size).into_drawing_area();
        chart::draw(&root, &fig, true, false).with_context(context)?;
    }
    Ok(())
}

/// The figure's size in pixels: the options' width and height, kept within 400 x 300 to 16384 x 16384.
fn figure_size(fig: &chart::Figure, options: &PlotOptions) -> (u32, u32) {
    let h = options.height.unwrap_or_else(|| chart::default_height(fig));
    (options.width.clamp(400, 16384), h.clamp(300, 16384))
}

/// The report figure as an SVG document in a string (what [`html_report`] inlines).
pub fn plot_report_svg(report: &Report, options: &PlotOptions) -> anyhow::Result<String> {
    let fig = chart::figure(report, options)?;
    let size = figure_size(&fig, options);
    let _ = ensure_font();
    let mut s = String::new();
    {
        let root = SVGBackend::with_string(&mut s, size).into_drawing_area();
        chart::draw(&root, &fig, true, false)?;
    }
    Ok(s)
}

/// The curves of the joint-angle panel: for each chosen rotational degree of freedom, its value in
/// degrees at each report frame time (`times[i]` for posture `i`; postures past the last frame are
/// left out).
pub(crate) fn angle_series(angles: &JointAngles, times: &[f64]) -> anyhow::Result<Vec<chart::AngleSeries>> {
    let sk = &angles.skeleton;
    let n_dof = sk.dof_count();
    if let Some(i) = angles.postures.iter().position(|p| p.q.len() != n_dof) {
        anyhow::bail!(
            "posture {i} of the motion has {} values but its skeleton {n_dof} degrees of freedom",
            angles.postures[i].q.len()
        );
    }
    let usable = &angles.postures;
    let rotation = |d: usize| sk.dof(d).kind == DofKind::Rotation;
    let dofs: Vec<usize> = if angles.joints.is_empty() {
        // The six rotational degrees of freedom (not the root's) with the widest range.
        let root = sk.root();
        let mut ranked: Vec<(usize, f64)> = (0..n_dof)
            .filter(|&d| rotation(d) && sk.dof_joint(d) != root)
            .map(|d| {
                let (lo, hi) = usable
                    .iter()
                    .map(|p| p.q[d])
                    .filter(|v| v.is_finite())
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
                (d, if hi >= lo { hi - lo } else { 0.0 })
            })
            .collect();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut v: Vec<usize> = ranked.into_iter().take(6).map(|(d, _)| d).collect();
        v.sort_unstable();
        v
    } else {
        let mut v = Vec::new();
        for name in &angles.joints {
            let j = sk.joint_index(name.trim()).ok_or_else(|| {
                anyhow::anyhow!(
                    "--joints: no joint '{}' in the skeleton (it has {})",
                    name.trim(),
                    sk.joints().iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(", ")
                )
            })?;
            v.extend(sk.dof_range(j).filter(|&d| rotation(d)));
        }
        v
    };
    let n = if times.is_empty() { usable.len() } else { usable.len().min(times.len()) };
    let time_of = |i: usize| times.get(i).copied().unwrap_or(i as f64);
    Ok(dofs
        .into_iter()
        .map(|d| {
            let j = sk.dof_joint(d);
            let axis = sk.dof(d).axis;
            let a = axis.abs();
            let letter = if a.x >= a.y && a.x >= a.z {
                'x'
            } else if a.y >= a.z {
                'y'
            } else {
                'z'
            };
            let k = d - sk.dof_start(j);
            let label = if (a.max_element() - 1.0).abs() < 1e-9 {
                format!("{} R{letter}", sk.joint(j).name)
            } else {
                format!("{} dof {k}", sk.joint(j).name)
            };
            let points =
                (0..n).map(|i| (time_of(i), Some(usable[i].q[d].to_degrees()).filter(|v| v.is_finite()))).collect();
            chart::AngleSeries { label, points }
        })
        .collect())
}
