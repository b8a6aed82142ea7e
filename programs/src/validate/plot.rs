//! SVG plot of the clearance along the path (hand-written: a polyline, axes, the margin line
//! and markers at the violations; no plotting crate is needed for that).

use super::report::{Problem, Report};

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The clearance profile of `report` over the TCP path length, with `margin` (m) drawn as a
/// dashed line and every violation marked in red.
pub fn clearance_svg(report: &Report, margin: f64) -> String {
    let (w, h) = (900.0, 360.0);
    let (l, r, t, b) = (70.0, 20.0, 40.0, 50.0);
    let c = &report.clearance;
    let xmax = c.tcp_path_m.last().copied().unwrap_or(0.0).max(1e-9);
    let ymax = c.cap.max(margin) * 1e3;
    let x = |v: f64| l + (w - l - r) * v / xmax;
    let y = |mm: f64| h - b - (h - t - b) * (mm.clamp(0.0, ymax) / ymax);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" font-family=\"sans-serif\" font-size=\"12\">\n"
    );
    s += "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n";
    s += &format!(
        "<text x=\"{l}\" y=\"22\" font-size=\"15\">{}: clearance along the path ({})</text>\n",
        esc(&report.program),
        if report.pass { "PASS" } else { "FAIL" }
    );
    // Axes and ticks.
    s += &format!(
        "<line x1=\"{l}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"black\"/>\n<line x1=\"{l}\" y1=\"{t}\" x2=\"{l}\" y2=\"{0}\" stroke=\"black\"/>\n",
        h - b,
        w - r
    );
    for k in 0..=5 {
        let mm = ymax * k as f64 / 5.0;
        s += &format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{mm:.0}</text>\n",
            l - 6.0,
            y(mm) + 4.0
        );
        let m = xmax * k as f64 / 5.0;
        s += &format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{m:.2}</text>\n",
            x(m),
            h - b + 18.0
        );
    }
    s += &format!(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">TCP path length (m)</text>\n",
        (l + w - r) / 2.0,
        h - 10.0
    );
    s += &format!(
        "<text x=\"16\" y=\"{}\" transform=\"rotate(-90 16 {})\" text-anchor=\"middle\">clearance (mm, capped at {:.0})</text>\n",
        (t + h - b) / 2.0,
        (t + h - b) / 2.0,
        c.cap * 1e3
    );
    // Margin.
    s += &format!(
        "<line x1=\"{l}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"orange\" stroke-dasharray=\"6,4\"/>\n",
        y(margin * 1e3),
        w - r
    );
    // The profile, thinned to at most ~2 points per pixel column.
    let n = c.clearance_m.len();
    let stride = (n / 2000).max(1);
    let mut pts = String::new();
    for i in (0..n).step_by(stride).chain(n.checked_sub(1)) {
        pts += &format!(
            "{:.1},{:.1} ",
            x(c.tcp_path_m[i]),
            y(c.clearance_m[i] * 1e3)
        );
    }
    s += &format!(
        "<polyline fill=\"none\" stroke=\"steelblue\" stroke-width=\"1.5\" points=\"{}\"/>\n",
        pts.trim_end()
    );
    for v in &report.violations {
        let i = v.sample.min(n.saturating_sub(1));
        let xv = c.tcp_path_m.get(i).copied().unwrap_or(0.0);
        let yv = match &v.problem {
            Problem::Collision { distance, .. } => distance * 1e3,
            _ => 0.0,
        };
        s += &format!(
            "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"4\" fill=\"red\"><title>{}</title></circle>\n",
            x(xv),
            y(yv),
            esc(&v.message)
        );
    }
    s += "</svg>\n";
    s
}
