//! OPVSM time and iterations against cloud size, with the power-law fits of the paper's
//! Table 5 (F1: time = a x^b, F2: time = a it^b, F3: iterations = a x).
//!
//! `cargo bench --bench scaling` prints the table and the fits and writes
//! `target/teabud-bench/scaling.csv` and `scaling.svg` (log-log plot). As in the paper, each
//! cloud is downsampled to several sizes (here a fixed-seed random subset of a dense
//! synthetic cloud). Two searches run on the very same clouds: the paper's (equal-spacing
//! start, no time budget) and the shipped estimator (voxel filter off, so the size is the
//! size searched). One core: run nothing else meanwhile.

use std::fmt::Write as _;
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use teabud::cloud::Point;
use teabud::pose::init::Init;
use teabud::pose::refine::Refine;
use teabud::pose::{PoseEstimator, PoseParams};
use teabud::source::synth::clouds::{CloudSynthParams, generate_one};

const SIZES: [usize; 11] = [100, 141, 200, 283, 400, 566, 800, 1131, 1600, 2263, 3200];
const CLOUDS: u64 = 6;

/// Least squares of ln y = ln a + b ln x; R^2 of the fitted curve on the linear values.
fn power_fit(xs: &[f64], ys: &[f64]) -> (f64, f64, f64) {
    let n = xs.len() as f64;
    let lx: Vec<f64> = xs.iter().map(|x| x.ln()).collect();
    let ly: Vec<f64> = ys.iter().map(|y| y.ln()).collect();
    let mx = lx.iter().sum::<f64>() / n;
    let my = ly.iter().sum::<f64>() / n;
    let sxy: f64 = lx.iter().zip(&ly).map(|(x, y)| (x - mx) * (y - my)).sum();
    let sxx: f64 = lx.iter().map(|x| (x - mx) * (x - mx)).sum();
    let b = sxy / sxx;
    let a = (my - b * mx).exp();
    (a, b, r2(xs, ys, |x| a * x.powf(b)))
}

/// Least squares of y = a x through the origin, with R^2.
fn prop_fit(xs: &[f64], ys: &[f64]) -> (f64, f64) {
    let a =
        xs.iter().zip(ys).map(|(x, y)| x * y).sum::<f64>() / xs.iter().map(|x| x * x).sum::<f64>();
    (a, r2(xs, ys, |x| a * x))
}

fn r2(xs: &[f64], ys: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    let my = ys.iter().sum::<f64>() / ys.len() as f64;
    let ss_res: f64 = xs.iter().zip(ys).map(|(x, y)| (y - f(*x)).powi(2)).sum();
    let ss_tot: f64 = ys.iter().map(|y| (y - my).powi(2)).sum();
    1.0 - ss_res / ss_tot
}

struct Run {
    size: usize,
    time_s: f64,
    iterations: f64,
}

fn measure(name: &str, params: &PoseParams, dense: &[Vec<Point>]) -> Vec<Run> {
    let mut est = PoseEstimator::new();
    let mut runs = Vec::new();
    for &size in &SIZES {
        for (ci, cloud) in dense.iter().enumerate() {
            let mut rng = ChaCha8Rng::seed_from_u64(ci as u64 * 1000 + size as u64);
            let mut pts = cloud.clone();
            pts.shuffle(&mut rng);
            pts.truncate(size);
            // Best of three: the least disturbed run.
            let mut best = f64::INFINITY;
            let mut it = 0;
            for _ in 0..3 {
                let t = Instant::now();
                let e = est.estimate(&pts, params).expect("synthetic cloud");
                best = best.min(t.elapsed().as_secs_f64());
                it = e.iterations;
                assert_eq!(
                    e.points_used + e.trimmed,
                    size,
                    "{name}: the voxel filter must be off"
                );
            }
            runs.push(Run {
                size,
                time_s: best,
                iterations: it as f64,
            });
        }
    }
    runs
}

fn report(name: &str, runs: &[Run], csv: &mut String) -> (f64, f64) {
    println!("\n{name}");
    println!("{:>6} {:>12} {:>12}", "points", "time ms med", "iters med");
    for &size in &SIZES {
        let mut t: Vec<f64> = runs
            .iter()
            .filter(|r| r.size == size)
            .map(|r| r.time_s * 1e3)
            .collect();
        let mut i: Vec<f64> = runs
            .iter()
            .filter(|r| r.size == size)
            .map(|r| r.iterations)
            .collect();
        t.sort_by(f64::total_cmp);
        i.sort_by(f64::total_cmp);
        println!(
            "{size:>6} {:>12.3} {:>12.0}",
            t[t.len() / 2],
            i[i.len() / 2]
        );
    }
    for r in runs {
        let _ = writeln!(csv, "{name},{},{},{}", r.size, r.time_s, r.iterations);
    }
    let xs: Vec<f64> = runs.iter().map(|r| r.size as f64).collect();
    let ts: Vec<f64> = runs.iter().map(|r| r.time_s).collect();
    let its: Vec<f64> = runs.iter().map(|r| r.iterations).collect();
    let (a1, b1, r1) = power_fit(&xs, &ts);
    let (a2, b2, rr2) = power_fit(&its, &ts);
    let (a3, r3) = prop_fit(&xs, &its);
    let (a4, b4, r4) = power_fit(&xs, &its);
    println!(
        "F1 time(s) = a x^b:     a = {a1:.3e}  b = {b1:.3}  R2 = {r1:.4}   (paper: 1.71e-6, 1.889, 0.9992)"
    );
    println!(
        "F2 time(s) = a it^b:    a = {a2:.3e}  b = {b2:.3}  R2 = {rr2:.4}   (paper: 2.45e-7, 1.717, 0.9994)"
    );
    println!(
        "F3 iterations = a x:    a = {a3:.3}              R2 = {r3:.4}   (paper: 6.375, 0.9995)"
    );
    println!("   iterations = a x^b:  a = {a4:.3e}  b = {b4:.3}  R2 = {r4:.4}");
    (a1, b1)
}

/// One method's runs in the plot: name, runs, colour, F1 fit (a, b).
type Series<'a> = (&'a str, &'a [Run], &'a str, (f64, f64));

fn svg(series: &[Series]) -> String {
    let (w, h, m) = (640.0, 420.0, 60.0);
    let (x0, x1) = (
        (SIZES[0] as f64).log10(),
        (SIZES[SIZES.len() - 1] as f64).log10(),
    );
    let all: Vec<f64> = series
        .iter()
        .flat_map(|s| s.1.iter().map(|r| (r.time_s * 1e3).log10()))
        .collect();
    let y0 = all.iter().cloned().fold(f64::INFINITY, f64::min).floor();
    let y1 = all.iter().cloned().fold(f64::NEG_INFINITY, f64::max).ceil();
    let px = |x: f64| m + (x.log10() - x0) / (x1 - x0) * (w - 2.0 * m);
    let py = |ms: f64| h - m - (ms.log10() - y0) / (y1 - y0) * (h - 2.0 * m);
    let mut s = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n"
    );
    let _ = writeln!(
        s,
        "<text x='{}' y='20' text-anchor='middle' font-size='14'>OPVSM time vs cloud size (log-log)</text>",
        w / 2.0
    );
    for &size in &SIZES {
        let _ = writeln!(
            s,
            "<text x='{:.1}' y='{}' text-anchor='middle'>{size}</text>",
            px(size as f64),
            h - m + 18.0
        );
    }
    for e in (y0 as i32)..=(y1 as i32) {
        let y = py(10f64.powi(e));
        let _ = writeln!(
            s,
            "<line x1='{m}' x2='{}' y1='{y:.1}' y2='{y:.1}' stroke='#ddd'/><text x='{}' y='{:.1}' text-anchor='end'>{} ms</text>",
            w - m,
            m - 6.0,
            y + 4.0,
            10f64.powi(e)
        );
    }
    let _ = writeln!(
        s,
        "<text x='{}' y='{}' text-anchor='middle'>points in the searched cloud</text>",
        w / 2.0,
        h - 15.0
    );
    for (k, (name, runs, colour, (a, b))) in series.iter().enumerate() {
        for r in runs.iter() {
            let _ = writeln!(
                s,
                "<circle cx='{:.1}' cy='{:.1}' r='2.5' fill='{colour}' fill-opacity='0.6'/>",
                px(r.size as f64),
                py(r.time_s * 1e3)
            );
        }
        let (xa, xb) = (SIZES[0] as f64, SIZES[SIZES.len() - 1] as f64);
        let _ = writeln!(
            s,
            "<line x1='{:.1}' y1='{:.1}' x2='{:.1}' y2='{:.1}' stroke='{colour}'/>",
            px(xa),
            py(a * xa.powf(*b) * 1e3),
            px(xb),
            py(a * xb.powf(*b) * 1e3)
        );
        let _ = writeln!(
            s,
            "<text x='{}' y='{}' fill='{colour}'>{name}: t = {a:.2e} x^{b:.2}</text>",
            m + 10.0,
            m + 16.0 * k as f64
        );
    }
    s.push_str("</svg>\n");
    s
}

fn main() {
    // Dense clouds near the camera: at least 3200 points each.
    let p = CloudSynthParams {
        distance_m: (0.2, 0.22),
        ..Default::default()
    };
    let dense: Vec<Vec<Point>> = (0..200)
        .map(|i| generate_one(21, i, &p).points)
        .filter(|c| c.len() >= 3200)
        .take(CLOUDS as usize)
        .collect();
    assert_eq!(
        dense.len(),
        CLOUDS as usize,
        "not enough dense synthetic clouds"
    );
    // Voxel filter off (a cell far below the point spacing), no time budget.
    let base = PoseParams {
        budget: Duration::from_secs(60),
        max_iterations: usize::MAX,
        voxel_cell: [1e-7; 3],
        max_points: 100_000,
        ..PoseParams::default()
    };
    let paper = PoseParams {
        init: Init::Paper,
        refine: Refine::Off,
        ..base
    };
    let mut csv = String::from("method,points,time_s,iterations\n");
    let rp = measure("paper", &paper, &dense);
    let fp = report(
        "OPVSM as the paper (equal-spacing start, no refinement)",
        &rp,
        &mut csv,
    );
    let rs = measure("shipped", &base, &dense);
    let fs = report(
        "OPVSM as shipped (start hypotheses, stem choice, junction refinement)",
        &rs,
        &mut csv,
    );
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/teabud-bench");
    std::fs::create_dir_all(&dir).expect("bench output dir");
    std::fs::write(dir.join("scaling.csv"), csv).expect("csv");
    std::fs::write(
        dir.join("scaling.svg"),
        svg(&[
            ("paper", &rp, "#c0392b", fp),
            ("shipped", &rs, "#2471a3", fs),
        ]),
    )
    .expect("svg");
    println!("\nwrote {}", dir.join("scaling.{csv,svg}").display());
}
