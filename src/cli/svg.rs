//! A picture of one fit: the searched cloud projected through the camera (x/z, y/z), each
//! point coloured by the graph element that owns it, the graph, the pose axes and the
//! picking point. Plain SVG text, viewable in any browser.

use std::fmt::Write as _;

use nalgebra::Vector3;
use teabud::cloud::Point;
use teabud::pose::Estimate;

/// Colours of the graph elements: vertex v_i (edges to it use a lighter shade).
pub const VERTEX_RGB: [[u8; 3]; 8] = [
    [255, 255, 255],
    [220, 40, 40],
    [40, 180, 60],
    [50, 90, 230],
    [200, 60, 200],
    [230, 150, 30],
    [30, 200, 200],
    [150, 150, 150],
];

/// The lighter shade used for an edge's points.
pub fn lighter(c: [u8; 3]) -> [u8; 3] {
    c.map(|v| v / 2 + 100)
}

/// Per-point colours of `cloud` by owner in the fit `e` (grey without vertices).
pub fn owner_colours(cloud: &[Point], e: &Estimate) -> Vec<[u8; 3]> {
    if e.vertices.is_empty() {
        return vec![[180, 180, 180]; cloud.len()];
    }
    let n = e.vertices.len() - 1;
    let mut owners = Vec::new();
    teabud::pose::loss::owners(cloud, &e.vertices, &mut owners);
    owners
        .iter()
        .map(|&o| {
            let o = o as usize;
            if o <= n {
                VERTEX_RGB[o]
            } else {
                lighter(VERTEX_RGB[o - n])
            }
        })
        .collect()
}

/// The SVG document of the fit `e` on `cloud` (the searched cloud), `title` on top.
pub fn fit_svg(cloud: &[Point], e: &Estimate, title: &str) -> String {
    const SIZE: f64 = 560.0;
    const MARGIN: f64 = 30.0;
    let proj = |p: Vector3<f64>| (p.x / p.z, p.y / p.z);
    let v = |p: &Point| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let (mut u0, mut u1, mut w0, mut w1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in cloud {
        let (a, b) = proj(v(p));
        (u0, u1, w0, w1) = (u0.min(a), u1.max(a), w0.min(b), w1.max(b));
    }
    let span = (u1 - u0).max(w1 - w0).max(1e-9);
    let xy = |p: Vector3<f64>| {
        let (a, b) = proj(p);
        (
            MARGIN + (a - u0) / span * SIZE,
            MARGIN + 20.0 + (b - w0) / span * SIZE,
        )
    };
    let (w, h) = (SIZE + 2.0 * MARGIN, SIZE + 2.0 * MARGIN + 60.0);
    let mut s = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='12'>\n\
         <rect width='100%' height='100%' fill='#202020'/>\n\
         <text x='{MARGIN}' y='22' fill='#eee' font-size='14'>{title}</text>\n"
    );
    // Far points first, so the nearer surface is drawn on top.
    let colours = owner_colours(cloud, e);
    let mut order: Vec<usize> = (0..cloud.len()).collect();
    order.sort_by(|&a, &b| cloud[b][2].total_cmp(&cloud[a][2]));
    for i in order {
        let (x, y) = xy(v(&cloud[i]));
        let [r, g, b] = colours[i];
        let _ = writeln!(
            s,
            "<circle cx='{x:.1}' cy='{y:.1}' r='2' fill='rgb({r},{g},{b})'/>"
        );
    }
    if let Some(v0) = e.vertices.first() {
        let (ax, ay) = xy(v(v0));
        for t in &e.vertices[1..] {
            let (bx, by) = xy(v(t));
            let _ = writeln!(
                s,
                "<line x1='{ax:.1}' y1='{ay:.1}' x2='{bx:.1}' y2='{by:.1}' stroke='#ffdc00' stroke-width='1.5'/>"
            );
        }
        for p in e.vertices.iter() {
            let (x, y) = xy(v(p));
            let _ = writeln!(
                s,
                "<circle cx='{x:.1}' cy='{y:.1}' r='5' fill='none' stroke='#ffdc00' stroke-width='2'/>"
            );
        }
    }
    // Pose axes, 10 mm long: X red, Y green, Z blue; the picking point as a white cross.
    let o = e.pose.origin;
    let (ox, oy) = xy(o);
    let m = e.pose.rotation.matrix();
    for (k, colour) in ["#ff4040", "#40ff40", "#4080ff"].iter().enumerate() {
        let axis: Vector3<f64> = m.column(k).into();
        let (x, y) = xy(o + axis * 0.01);
        let _ = writeln!(
            s,
            "<line x1='{ox:.1}' y1='{oy:.1}' x2='{x:.1}' y2='{y:.1}' stroke='{colour}' stroke-width='3'/>"
        );
    }
    let (px, py) = xy(e.picking_point);
    let _ = writeln!(
        s,
        "<path d='M{:.1},{:.1}h12M{:.1},{:.1}v12' stroke='white' stroke-width='2'/>",
        px - 6.0,
        py,
        px,
        py - 6.0
    );
    let legend = [
        "points by owner: v0 white, stem red, bud green, leaf blue (their edges lighter); searched graph yellow"
            .to_string(),
        format!(
            "refined pose: X red, Y green, Z blue (10 mm); picking point white cross; {} points searched in {:.2} ms",
            cloud.len(),
            e.elapsed.as_secs_f64() * 1e3
        ),
    ];
    for (k, line) in legend.iter().enumerate() {
        let y = h - 30.0 + 15.0 * k as f64;
        let _ = writeln!(
            s,
            "<text x='{MARGIN}' y='{y:.0}' fill='#bbb' font-size='11'>{line}</text>"
        );
    }
    s.push_str("</svg>\n");
    s
}
