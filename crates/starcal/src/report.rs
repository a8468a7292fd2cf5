//! The HTML report of `starcal diagnose --report DIR`: `index.html` and its PNG figures
//! (residual quiver map before and after, radial and tangential profile, residuals against
//! magnitude and temperature, the effect ranking).

use crate::plot::{ensure_font, plot_err};
use plotters::prelude::*;
use serde_json::Value;
use starcal_core::diagnose::{Dataset, Diagnosis};
use starcal_core::{Error, Vec2};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const BLUE: RGBColor = RGBColor(31, 119, 180);
const RED: RGBColor = RGBColor(214, 39, 40);
const GREEN: RGBColor = RGBColor(44, 160, 44);
const GREY: RGBColor = RGBColor(150, 150, 150);

/// Binned mean residual vectors of `res` on an `n x n` grid.
fn binned(d: &Diagnosis, data: &Dataset, res: &[Vec<Vec2>], n: usize) -> Vec<(Vec2, Vec2, usize)> {
    let (w, h) = (d.trusted_camera.width, d.trusted_camera.height);
    let mut sum = vec![Vec2::zeros(); n * n];
    let mut cnt = vec![0usize; n * n];
    for (fr, rf) in data.frames.iter().zip(res) {
        for (st, r) in fr.stars.iter().zip(rf) {
            let px = st.px;
            let i = ((px.x / w * n as f64) as usize).min(n - 1);
            let j = ((px.y / h * n as f64) as usize).min(n - 1);
            sum[j * n + i] += r;
            cnt[j * n + i] += 1;
        }
    }
    let mut out = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let c = cnt[j * n + i];
            if c > 0 {
                out.push((
                    Vec2::new(
                        (i as f64 + 0.5) * w / n as f64,
                        (j as f64 + 0.5) * h / n as f64,
                    ),
                    sum[j * n + i] / c as f64,
                    c,
                ));
            }
        }
    }
    out
}

fn quiver(path: &Path, d: &Diagnosis, data: &Dataset) -> Result<(), Error> {
    ensure_font();
    let root = BitMapBackend::new(path, (1200, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let areas = root.split_evenly((1, 2));
    let n = ((d.n_stars as f64 / 15.0).sqrt() as usize).clamp(3, 12);
    let before = binned(d, data, &d.trusted_residuals, n);
    let after = binned(d, data, &d.final_residuals, n);
    let max = before.iter().map(|b| b.1.norm()).fold(1e-6, f64::max);
    let (w, h) = (d.trusted_camera.width, d.trusted_camera.height);
    // the longest arrow is 0.8 of a cell
    let scale = 0.8 * w / n as f64 / max;
    for (area, cells, title) in [
        (&areas[0], &before, "trusted model"),
        (&areas[1], &after, "with the accepted effects"),
    ] {
        let mut ch = ChartBuilder::on(area)
            .caption(
                format!("mean residual per cell ({title}); longest {max:.3} px"),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..w, h..0.0)
            .map_err(|e| plot_err(path, e))?;
        ch.configure_mesh()
            .x_desc("x (px)")
            .y_desc("y (px)")
            .disable_mesh()
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (c, m, _) in cells {
            let tip = c + m * scale;
            ch.draw_series(std::iter::once(PathElement::new(
                vec![(c.x, c.y), (tip.x, tip.y)],
                BLUE.stroke_width(2),
            )))
            .map_err(|e| plot_err(path, e))?;
            ch.draw_series(std::iter::once(Circle::new(
                (tip.x, tip.y),
                3,
                BLUE.filled(),
            )))
            .map_err(|e| plot_err(path, e))?;
            ch.draw_series(std::iter::once(Circle::new((c.x, c.y), 2, GREY.filled())))
                .map_err(|e| plot_err(path, e))?;
        }
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}

/// A scatter panel: title, x label, y label, points, binned means.
type Scatter<'a> = (&'a str, &'a str, &'a str, Vec<(f64, f64)>, Vec<(f64, f64)>);

fn scatter_panels(path: &Path, panels: &[Scatter]) -> Result<(), Error> {
    ensure_font();
    let root = BitMapBackend::new(path, (600 * panels.len() as u32, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for ((title, xl, yl, pts, line), area) in panels.iter().zip(areas.iter()) {
        let all = pts.iter().chain(line.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in all {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        if !(x1 > x0) {
            x0 -= 1.0;
            x1 += 1.0;
        }
        if !(y1 > y0) {
            y0 -= 1.0;
            y1 += 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        let mut ch = ChartBuilder::on(area)
            .caption(*title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| plot_err(path, e))?;
        ch.configure_mesh()
            .x_desc(*xl)
            .y_desc(*yl)
            .draw()
            .map_err(|e| plot_err(path, e))?;
        ch.draw_series(
            pts.iter()
                .map(|&(x, y)| Circle::new((x, y), 2, GREY.mix(0.6).filled())),
        )
        .map_err(|e| plot_err(path, e))?;
        if !line.is_empty() {
            ch.draw_series(LineSeries::new(line.iter().copied(), RED.stroke_width(3)))
                .map_err(|e| plot_err(path, e))?;
            ch.draw_series(
                line.iter()
                    .map(|&(x, y)| Circle::new((x, y), 4, RED.filled())),
            )
            .map_err(|e| plot_err(path, e))?;
        }
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}

/// Means of `y` in (at most) `nb` equal-count bins of `x`, at least three points a bin.
fn bin_means(pts: &[(f64, f64)], nb: usize) -> Vec<(f64, f64)> {
    let mut p = pts.to_vec();
    p.sort_by(|a, b| a.0.total_cmp(&b.0));
    let nb = nb.min(p.len() / 3);
    if nb < 2 {
        return Vec::new();
    }
    let per = p.len() / nb;
    (0..nb)
        .map(|k| {
            let c = &p[k * per..if k + 1 == nb { p.len() } else { (k + 1) * per }];
            let n = c.len() as f64;
            (
                c.iter().map(|q| q.0).sum::<f64>() / n,
                c.iter().map(|q| q.1).sum::<f64>() / n,
            )
        })
        .collect()
}

/// Whether values `xs` span more than a factor of 100 in size (then the ranking's axis is
/// symmetric-logarithmic, [`symlog`], so that a huge value does not hide the others).
fn wide_span(xs: &[f64]) -> bool {
    let sizes: Vec<f64> = xs
        .iter()
        .map(|x| x.abs())
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    let hi = sizes.iter().copied().fold(0.0, f64::max);
    let lo = sizes.iter().copied().fold(f64::INFINITY, f64::min);
    hi > 100.0 * lo.max(1.0)
}

/// `sign(x) log10(1 + |x|)`: linear near 0, logarithmic beyond 1, either sign.
fn symlog(x: f64) -> f64 {
    x.signum() * (1.0 + x.abs()).log10()
}

fn ranking(path: &Path, d: &Diagnosis) -> Result<(), Error> {
    ensure_font();
    let rows: Vec<(&str, f64, bool)> = d
        .effects
        .iter()
        .filter(|s| s.skipped.is_none())
        .map(|s| (s.effect.name(), s.held_out_improvement, s.passes))
        .collect();
    let values: Vec<f64> = rows.iter().map(|r| r.1).collect();
    let log = wide_span(&values);
    let tf = |x: f64| if log { symlog(x) } else { x };
    let root =
        BitMapBackend::new(path, (900, 60 + 34 * rows.len().max(1) as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let lo = rows.iter().map(|r| tf(r.1)).fold(0.0, f64::min);
    let hi = rows.iter().map(|r| tf(r.1)).fold(tf(1.0), f64::max);
    let pad = 0.12 * (hi - lo);
    let n = rows.len().max(1);
    let mut ch = ChartBuilder::on(&root)
        .caption(
            format!(
                "held-out improvement of -2 ln L, each effect added to the trusted model{}",
                if log { " (symmetric log scale)" } else { "" }
            ),
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(200)
        .build_cartesian_2d(
            (lo - if lo < 0.0 { pad } else { 0.0 })..(hi + pad),
            0.0..n as f64,
        )
        .map_err(|e| plot_err(path, e))?;
    // on the log axis the ticks are 0 and the decades of the original value (drawn below),
    // on the linear one plotters' own
    ch.configure_mesh()
        .disable_y_mesh()
        .y_labels(0)
        .x_labels(if log { 0 } else { 10 })
        .x_desc("held-out improvement (chi2 units)")
        .draw()
        .map_err(|e| plot_err(path, e))?;
    let anchor = |h| {
        TextStyle::from(("sans-serif", 15).into_font()).pos(plotters::style::text_anchor::Pos::new(
            h,
            plotters::style::text_anchor::VPos::Center,
        ))
    };
    use plotters::style::text_anchor::{HPos, VPos};
    if log {
        let (x_lo, x_hi) = (lo - if lo < 0.0 { pad } else { 0.0 }, hi + pad);
        let decades = (0..=9).map(|k| 10f64.powi(k));
        let ticks = std::iter::once(0.0)
            .chain(decades.clone())
            .chain(decades.map(|v| -v));
        let below = TextStyle::from(("sans-serif", 13).into_font()).pos(
            plotters::style::text_anchor::Pos::new(HPos::Center, VPos::Top),
        );
        for v in ticks.filter(|v| (x_lo..=x_hi).contains(&symlog(*v))) {
            let x = symlog(v);
            ch.draw_series(std::iter::once(PathElement::new(
                vec![(x, 0.0), (x, n as f64)],
                GREY.mix(0.35).stroke_width(1),
            )))
            .map_err(|e| plot_err(path, e))?;
            let (px, py) = ch.backend_coord(&(x, 0.0));
            root.draw(&Text::new(format!("{v}"), (px, py + 6), below.clone()))
                .map_err(|e| plot_err(path, e))?;
        }
    }
    for (i, r) in rows.iter().enumerate() {
        let y = (n - 1 - i) as f64;
        let c = if r.2 { GREEN } else { GREY };
        let x = tf(r.1);
        ch.draw_series(std::iter::once(Rectangle::new(
            [(0.0_f64.min(x), y + 0.15), (0.0_f64.max(x), y + 0.85)],
            c.filled(),
        )))
        .map_err(|e| plot_err(path, e))?;
        // the name, right-aligned in the label area
        let (px, py) = ch.backend_coord(&(lo - if lo < 0.0 { pad } else { 0.0 }, y + 0.5));
        root.draw(&Text::new(
            r.0.to_string(),
            (px - 8, py),
            anchor(HPos::Right),
        ))
        .map_err(|e| plot_err(path, e))?;
        // the value at the end of its bar, outside it
        let (bx, by) = ch.backend_coord(&(x, y + 0.5));
        let (pos, dx) = if x < 0.0 {
            (HPos::Right, -4)
        } else {
            (HPos::Left, 4)
        };
        root.draw(&Text::new(
            format!("{:.1}", r.1),
            (bx + dx, by),
            anchor(pos),
        ))
        .map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}

/// ` UNIT` of a parameter of the JSON (nothing for a pure number).
fn unit_text(p: &Value) -> String {
    esc(&crate::diagnosis::unit_suffix(
        p["unit"].as_str().unwrap_or(""),
    ))
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A folder claimed for a report ([`claim_report_dir`]): the only way to [`write_report`].
#[derive(Debug, Clone)]
pub struct ReportDir {
    dir: PathBuf,
    self_contained: bool,
}

impl ReportDir {
    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// The report's `index.html` with its figures embedded (PNG data URIs), one file to send
    /// on; the PNG files are written beside it as well.
    #[must_use]
    pub fn self_contained(mut self, yes: bool) -> Self {
        self.self_contained = yes;
        self
    }
}

/// RFC 4648 base64 of `bytes` (the figures of a self-contained report).
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(c.get(1).copied().unwrap_or(0)) << 8)
            | u32::from(c.get(2).copied().unwrap_or(0));
        for k in 0..4 {
            if k <= c.len() {
                out.push(char::from(A[(n >> (18 - 6 * k)) as usize & 63]));
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// `html` with every `src="NAME.png"` of a figure in `dir` replaced by its data URI.
fn embed_figures(html: &str, dir: &Path) -> Result<String, Error> {
    let mut out = String::with_capacity(html.len());
    let mut rest = html;
    while let Some(i) = rest.find("src=\"") {
        let (head, tail) = rest.split_at(i + 5);
        out.push_str(head);
        let end = tail.find('"').unwrap_or(tail.len());
        let name = &tail[..end];
        // the report's own figures: a bare file name of a PNG it wrote
        let own = Path::new(name).extension().is_some_and(|e| e == "png") && !name.contains('/');
        if own {
            let path = dir.join(name);
            let bytes = std::fs::read(&path).map_err(|e| {
                Error::input(
                    path.display().to_string(),
                    0,
                    "",
                    format!("cannot read the figure: {e}"),
                )
            })?;
            out.push_str("data:image/png;base64,");
            out.push_str(&base64(&bytes));
        } else {
            out.push_str(name);
        }
        rest = &tail[end..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Claims `dir` for a report of the diagnosis of `inputs` before the diagnosis runs
/// ([`crate::files::claim_folder`] with the option `--report`: a new folder or one starcal
/// wrote; a folder of the user's only with `force`; never the folder of an input).
pub fn claim_report_dir(dir: &Path, inputs: &[&Path], force: bool) -> Result<ReportDir, Error> {
    crate::files::claim_folder(dir, "--report", inputs, force)?;
    Ok(ReportDir {
        dir: dir.to_path_buf(),
        self_contained: false,
    })
}

/// Writes the HTML report (`DIR/index.html` and its figures) of the diagnosis of `obs` into
/// the folder claimed for it.
pub fn write_report(
    dir: &ReportDir,
    d: &Diagnosis,
    data: &Dataset,
    v: &Value,
    obs: &Path,
) -> Result<(), Error> {
    let embed = dir.self_contained;
    let dir = dir.path();
    quiver(&dir.join("quiver.png"), d, data)?;
    // radial profile
    let c = Vec2::new(
        d.trusted_camera.get(starcal_core::Param::X0),
        d.trusted_camera.get(starcal_core::Param::Y0),
    );
    let mut rad = Vec::new();
    let mut tan = Vec::new();
    let mut by_mag = Vec::new();
    let mut by_temp = Vec::new();
    for (fr, rf) in data.frames.iter().zip(&d.trusted_residuals) {
        for (st, r) in fr.stars.iter().zip(rf) {
            let dd = st.px - c;
            let n = dd.norm().max(1e-9);
            let er = dd / n;
            let et = Vec2::new(-er.y, er.x);
            rad.push((n, r.dot(&er)));
            tan.push((n, r.dot(&et)));
            if let Some(m) = st.mag {
                by_mag.push((m, r.norm()));
            }
            if let Some(t) = fr.temp_c {
                by_temp.push((t, r.dot(&er)));
            }
        }
    }
    scatter_panels(
        &dir.join("radial.png"),
        &[
            (
                "radial residual",
                "r (px)",
                "radial (px)",
                rad.clone(),
                bin_means(&rad, 8),
            ),
            (
                "tangential residual",
                "r (px)",
                "tangential (px)",
                tan.clone(),
                bin_means(&tan, 8),
            ),
        ],
    )?;
    let mut panels = Vec::new();
    if !by_mag.is_empty() {
        panels.push((
            "|residual| against magnitude",
            "magnitude",
            "|r| (px)",
            by_mag.clone(),
            bin_means(&by_mag, 8),
        ));
    }
    if !by_temp.is_empty() {
        panels.push((
            "radial residual against temperature",
            "temperature (C)",
            "radial (px)",
            by_temp.clone(),
            bin_means(&by_temp, 8),
        ));
    }
    let has_trends = !panels.is_empty();
    let (has_mag, has_temp) = (!by_mag.is_empty(), !by_temp.is_empty());
    if has_trends {
        scatter_panels(&dir.join("trends.png"), &panels)?;
    }
    ranking(&dir.join("ranking.png"), d)?;

    let g = &v["gap"];
    let vd = &v["verdict"];
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>starcal diagnosis: {}</title>\
<style>body{{font-family:sans-serif;max-width:1250px;margin:2em auto;color:#222}}\
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}\
th{{background:#f3f3f3}}td.l{{text-align:left}}tr.pass td{{background:#e8f5e9}}img{{max-width:100%}}\
.verdict{{font-size:1.3em;padding:.6em;background:#f5f5ff;border-left:5px solid #36c}}.note{{color:#555;font-style:italic}}</style></head><body>",
        esc(&obs.display().to_string())
    );
    let _ = write!(h, "<h1>Sim-to-real gap diagnosis</h1><p>{} &mdash; {}, {}; held out by {} ({}); trusted model {} with noise {} px, free {}.</p>",
        esc(&obs.display().to_string()), crate::text::count(d.n_frames, "frame", "frames"),
        crate::text::count(d.n_stars, "star", "stars"), d.folds_by, crate::text::count(d.folds, "fold", "folds"),
        esc(v["trusted"]["model"].as_str().unwrap_or("")), v["trusted"]["noise_px"], esc(&v["trusted"]["free"].to_string()));
    // the verdict in the words of the text output (verdict.summary)
    let names: Vec<String> = d
        .verdict
        .effects
        .iter()
        .map(|e| {
            if d.verdict.tentative.contains(e) {
                format!("{} (tentative)", e.name())
            } else {
                e.name().to_string()
            }
        })
        .collect();
    let mut verdict = if names.is_empty() {
        String::new()
    } else {
        format!("Verdict: <b>{}</b>.", esc(&names.join(" + ")))
    };
    for line in crate::diagnosis::verdict_sentences(d) {
        if !line.starts_with("effects: ") {
            let _ = write!(verdict, "<br>{}", esc(&line));
        }
    }
    let verdict = verdict.trim_start_matches("<br>").to_string();
    let _ = write!(h, "<p class=\"verdict\">{verdict}</p>");
    let _ = write!(h, "<h2>1. The gap</h2><table><tr><th></th><th>real</th><th>simulated (mean &plusmn; sd of replicas)</th></tr>\
<tr><td class=l>&chi;&sup2;/&nu;</td><td>{:.4}</td><td>{:.4} &plusmn; {:.4}</td></tr>\
<tr><td class=l>RMS residual (px)</td><td>{:.4}</td><td>{:.4}</td></tr>\
<tr><td class=l>interstar statistic (\")</td><td>{:.3}</td><td>{:.3}</td></tr></table>\
<p>&chi;&sup2; = {:.1} on &nu; = {} degrees of freedom, p = {:.3e} (empirical {:.3}); the omnibus test {}{}.</p>",
        d.gap.chi2_dof_real, d.gap.chi2_dof_sim, d.gap.chi2_dof_sim_std, d.gap.rms_real_px, d.gap.rms_sim_px,
        d.gap.interstar_real_arcsec, d.gap.interstar_sim_arcsec, d.gap.chi2_real, d.gap.dof, d.gap.p_value, d.gap.p_value_sim,
        if d.gap.omnibus_significant { "finds a <b>significant</b> gap" } else { "finds no significant gap" },
        if d.gap.effect_beyond_omnibus { "; the selection found an effect it missed (section 3)" } else { "" });
    let _ = g;
    let _ = write!(h, "<h2>2. Where it lies</h2><img src=\"quiver.png\" alt=\"quiver\"><img src=\"radial.png\" alt=\"radial profile\">");
    if has_trends {
        let _ = write!(h, "<img src=\"trends.png\" alt=\"trends\">");
    }
    // say why a figure is missing
    let missing: Vec<&str> = [
        (
            !has_mag,
            "residuals against magnitude: the observations have no mag column",
        ),
        (
            !has_temp,
            "residuals against temperature: the frames have no temp_c",
        ),
    ]
    .into_iter()
    .filter_map(|(m, why)| m.then_some(why))
    .collect();
    if !missing.is_empty() {
        let _ = write!(
            h,
            "<p class=note>Not drawn: {}.</p>",
            esc(&missing.join("; "))
        );
    }
    let _ = write!(
        h,
        "<table><tr><th>kind</th><th>finding</th><th>z</th><th>p</th></tr>"
    );
    let empty = Vec::new();
    for f in v["where"].as_array().unwrap_or(&empty).iter().take(40) {
        let _ = write!(
            h,
            "<tr><td class=l>{}</td><td class=l>{}</td><td>{:.1}</td><td>{:.1e}</td></tr>",
            esc(f["kind"].as_str().unwrap_or("")),
            esc(f["what"].as_str().unwrap_or("")),
            f["z"].as_f64().unwrap_or(0.0),
            f["p_value"].as_f64().unwrap_or(1.0)
        );
    }
    let _ = write!(h, "</table><p>Findings flagged beyond what the noise explains (Bonferroni within each family); {} in all.</p>",
        v["where"].as_array().map_or(0, Vec::len));
    let _ = write!(h, "<h2>3. Which effect</h2><img src=\"ranking.png\" alt=\"ranking\"><p>Structured effects first, each added to the trusted model at its noise (LRT and held-out improvement over the dispersion &chi;&sup2;/&nu; of the model with the effect); then the noise effects, added to the structured model.</p><table><tr><th>effect</th><th>k</th><th>LRT</th><th>p</th><th>&Delta;BIC</th><th>held-out improvement</th><th>held-out RMS (px)</th><th>held-out gap</th><th>parameters</th><th>why not chosen</th></tr>");
    let mut phase = "";
    for s in v["effects"].as_array().unwrap_or(&empty) {
        let ph = s["phase"].as_str().unwrap_or("");
        if ph != phase {
            phase = ph;
            let _ = write!(
                h,
                "<tr><th colspan=10 class=l>{} effects</th></tr>",
                esc(ph)
            );
        }
        if s["fitted"] == false {
            let _ = write!(
                h,
                "<tr><td class=l>{}</td><td colspan=9 class=l>not fitted: {}</td></tr>",
                esc(s["name"].as_str().unwrap_or("")),
                esc(s["skipped"].as_str().unwrap_or(""))
            );
            continue;
        }
        let params: Vec<String> = s["params"]
            .as_array()
            .unwrap_or(&empty)
            .iter()
            .map(|p| {
                format!(
                    "{} = {:.3e} &plusmn; {:.1e}{}",
                    esc(p["name"].as_str().unwrap_or("")),
                    p["value"].as_f64().unwrap_or(0.0),
                    p["sigma"].as_f64().unwrap_or(0.0),
                    unit_text(p)
                )
            })
            .collect();
        let _ = write!(h, "<tr{}><td class=l>{}</td><td>{}</td><td>{:.1}</td><td>{:.1e}</td><td>{:.1}</td><td>{:.1}</td><td>{:.4}</td><td>{:.4}</td><td class=l>{}</td><td class=l>{}</td></tr>",
            if s["passes"] == true { " class=pass" } else { "" },
            esc(s["name"].as_str().unwrap_or("")), s["k"], s["lrt"].as_f64().unwrap_or(0.0), s["lrt_p"].as_f64().unwrap_or(1.0),
            s["delta_bic"].as_f64().unwrap_or(0.0), s["held_out_improvement"].as_f64().unwrap_or(0.0),
            s["held_out_rms_px"].as_f64().unwrap_or(f64::NAN), s["held_out_gap"].as_f64().unwrap_or(f64::NAN), params.join("<br>"),
            esc(s["not_chosen"].as_str().unwrap_or("")));
    }
    let _ = write!(h, "</table><p>Green rows pass every test (likelihood ratio with Bonferroni correction, &Delta;BIC &lt; 0, held-out improvement &gt; 6&radic;k).</p>");
    let _ = write!(h, "<h2>4. How far it shrinks</h2><table><tr><th>model</th><th>held-out gap (model's noise)</th><th>held-out gap (trusted noise)</th><th>closed</th><th>held-out RMS (px)</th><th>stability</th></tr><tr><td class=l>trusted</td><td>{:.4}</td><td>{:.4}</td><td>&ndash;</td><td>{:.4}</td><td>&ndash;</td></tr>",
        d.verdict.gap_before, d.verdict.gap_before, d.verdict.rms_before_px);
    let mut name = String::from("trusted");
    for s in &d.verdict.steps {
        name.push_str(" + ");
        name.push_str(s.effect.name());
        let _ = write!(
            h,
            "<tr><td class=l>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.1}&nbsp;%</td><td>{:.4}</td><td>{}</td></tr>",
            esc(&name),
            s.gap_after,
            s.gap_after_trusted_noise,
            100.0 * s.shrink_fraction,
            s.held_out_rms_px,
            s.stability.map_or_else(
                || String::from("&ndash;"),
                |f| format!(
                    "{:.2}{}",
                    f,
                    if s.tentative { " (tentative)" } else { "" }
                )
            )
        );
    }
    let _ = write!(h, "</table>");
    let _ = write!(
        h,
        "<p>Structured effects close {} of the held-out gap at the trusted noise; the centroid noise left is {:.3} &plusmn; {:.3} times the trusted {} px (gap noise &radic;(2/&nu;) = {:.4}; stability over {} Bayesian-bootstrap resamples, tentative below {}).</p>",
        d.verdict.shrink_fraction_structured.map_or_else(
            || String::from("none (no structured effect, or no gap)"),
            |f| format!("{:.1}&nbsp;%", 100.0 * f)
        ),
        d.verdict.noise_excess,
        d.verdict.noise_excess_sigma,
        d.trusted_noise_px,
        d.verdict.gap_noise,
        d.verdict.stability_resamples,
        d.stability_threshold
    );
    for p in vd["params"].as_array().unwrap_or(&empty) {
        let list: Vec<String> = p["params"]
            .as_array()
            .unwrap_or(&empty)
            .iter()
            .map(|q| {
                format!(
                    "{} = {:.4e} &plusmn; {:.1e}{}",
                    esc(q["name"].as_str().unwrap_or("")),
                    q["value"].as_f64().unwrap_or(0.0),
                    q["sigma"].as_f64().unwrap_or(0.0),
                    unit_text(q)
                )
            })
            .collect();
        let _ = write!(
            h,
            "<p><b>{}</b>: {}</p>",
            esc(p["effect"].as_str().unwrap_or("")),
            list.join(", ")
        );
    }
    let _ = write!(h, "<p style=\"color:#777\">Made by starcal diagnose. The machine-readable result is in diagnosis.json.</p></body></html>");
    crate::files::write_file(&dir.join("diagnosis.json"), &v.to_string())?;
    if embed {
        h = embed_figures(&h, dir)?;
    }
    // the page last: a report folder with an index.html is complete
    crate::files::write_file(&dir.join("index.html"), &h)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{base64, symlog, wide_span};

    #[test]
    fn base64_is_rfc_4648() {
        // the test vectors of RFC 4648 section 10
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded);
        }
    }

    #[test]
    fn a_value_100_times_the_others_switches_the_ranking_to_a_log_axis() {
        assert!(wide_span(&[5.4, 2.9, -1340.6]));
        assert!(!wide_span(&[5.4, 2.9, -49.9]));
        assert_eq!(symlog(0.0), 0.0);
        assert!((symlog(-999.0) + 3.0).abs() < 1e-12);
    }
}
