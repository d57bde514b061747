//! `teabud cloud ...`: the extraction filters one at a time on PLY files, for tuning their
//! parameters and for comparing them with other tools (Open3D).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use std::time::Instant;

use teabud::cloud::align::Aligner;
use teabud::cloud::dbscan::{Dbscan, NOISE};
use teabud::cloud::extract::{DepthView, Extractor, NoCloud, StepTimes};
use teabud::cloud::ply::{self, WriteFormat};
use teabud::cloud::radius::RadiusFilter;
use teabud::cloud::{Point, VoxelFilter};
use teabud::eval::percentile;
use teabud::source::camera_file::CameraFile;
use teabud::source::image::{depth_preview, read_depth_png, read_rgb_png, write_rgb_png};

#[derive(Subcommand)]
pub enum CloudCmd {
    /// Radius outlier filter (Open3D's remove_radius_outlier): keep points with more than
    /// --min-points points, themselves included, strictly within --radius.
    Radius(RadiusCmd),
    /// DBSCAN (Open3D's cluster_dbscan): one label per input point, -1 for noise.
    Dbscan(DbscanCmd),
    /// The voxel filter: per occupied cell the point nearest the cell centre.
    Voxel(VoxelCmd),
    /// The whole extraction chain on one box of a depth frame: the bud's cloud, what each
    /// step kept, and its time.
    Extract(ExtractCmd),
}

#[derive(Args)]
pub struct ExtractCmd {
    /// Depth frame, 16-bit PNG in the camera's depth units.
    depth: PathBuf,
    /// camera.json of the frame (aligned depth is used as is; otherwise it is aligned to
    /// colour first, as librealsense's align block does).
    #[arg(long)]
    camera: PathBuf,
    /// The detection box "x1,y1,x2,y2", colour pixels.
    #[arg(long = "box", value_parser = parse_box)]
    bbox: [f32; 4],
    /// Config file (its `[extract]` section, and `[pose] up` for the stem step); default:
    /// built-in parameters.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The colour frame (PNG, the colour stream's size), for the chain's colour step; without
    /// it the chain runs on depth alone.
    #[arg(long)]
    color: Option<PathBuf>,
    /// Write the bud's cloud (after the voxel filter) here, PLY.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write a picture here (PNG): the aligned depth (near red to far blue, black holes),
    /// the box in white, the bud's pixels in magenta (those the colour step gave back in
    /// cyan).
    #[arg(long)]
    annotate: Option<PathBuf>,
    /// Run the chain this many times and report the median time (for benchmarking).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn parse_box(s: &str) -> Result<[f32; 4], String> {
    super::parse_floats(s, "x1,y1,x2,y2")
}

impl ExtractCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        // The stem step's up is the service's: the config's `[pose] up` (or its base's).
        let config = match &self.config {
            Some(path) => teabud::config::Config::load(path)?,
            None => teabud::config::Config::default(),
        };
        let (params, up) = (config.extract, config.up());
        let cam = CameraFile::load(&self.camera)?;
        let depth = read_depth_png(&self.depth)?;
        if (depth.width, depth.height) != (cam.depth.width, cam.depth.height) {
            anyhow::bail!(
                "{}: {}x{} pixels, but {} says the depth stream is {}x{}",
                self.depth.display(),
                depth.width,
                depth.height,
                self.camera.display(),
                cam.depth.width,
                cam.depth.height
            );
        }
        let (aligned, align_ms) = if cam.aligned {
            (depth.data, 0.0)
        } else {
            let t = Instant::now();
            let mut out = Vec::new();
            Aligner::new().align(
                &depth.data,
                &cam.depth,
                cam.depth_scale,
                &cam.depth_to_color,
                &cam.color,
                &mut out,
            )?;
            (out, t.elapsed().as_secs_f64() * 1e3)
        };
        let color = match &self.color {
            Some(path) => {
                let (w, h, rgb) = read_rgb_png(path)?;
                if (w, h) != (cam.color.width, cam.color.height) {
                    anyhow::bail!(
                        "{}: {w}x{h} pixels, but {} says the colour stream is {}x{}",
                        path.display(),
                        self.camera.display(),
                        cam.color.width,
                        cam.color.height
                    );
                }
                Some(rgb)
            }
            None => None,
        };
        let view = DepthView {
            data: &aligned,
            scale: cam.depth_scale,
            rgb: color.as_deref(),
            up: Some(up),
        };
        let mut ex = Extractor::new();
        let mut cloud = Vec::new();
        let mut runs = Vec::new();
        let mut result = Err(NoCloud::EmptyBox(self.bbox));
        for _ in 0..self.repeat.max(1) {
            result = ex.extract(view, &cam.color, self.bbox, &params, &mut cloud);
            if let Ok(s) = &result {
                runs.push(s.times);
            }
        }
        let median = |f: fn(&StepTimes) -> f64| {
            let v: Vec<f64> = runs.iter().map(f).collect();
            percentile(&v, 0.5)
        };
        let times = StepTimes {
            passthrough_us: median(|t| t.passthrough_us),
            radius_us: median(|t| t.radius_us),
            dbscan_us: median(|t| t.dbscan_us),
            choose_us: median(|t| t.choose_us),
            voxel_us: median(|t| t.voxel_us),
        };
        let total_us = median(StepTimes::total_us);
        if let Some(path) = &self.annotate {
            let mut rgb = depth_preview(&aligned);
            for &k in ex.cluster_pixels() {
                let c = &mut rgb[k as usize];
                *c = [255, c[1] / 5, 255];
            }
            for &k in ex.rescued_pixels() {
                rgb[k as usize] = [0, 255, 255];
            }
            draw_box(
                &mut rgb,
                cam.color.width as usize,
                cam.color.height as usize,
                self.bbox,
            );
            write_rgb_png(path, cam.color.width, cam.color.height, &rgb)?;
        }
        match &result {
            Ok(stats) => {
                if let Some(path) = &self.out {
                    ply::write(path, &cloud, None, WriteFormat::BinaryLe)?;
                }
                if self.json {
                    let j = serde_json::json!({
                        "status": "ok", "points": cloud.len(), "stats": stats, "align_ms": align_ms,
                        "repeat": runs.len(), "median_us": times, "median_total_us": total_us,
                    });
                    outln!("{}", serde_json::to_string_pretty(&j)?);
                } else {
                    outln!(
                        "box {:?}: {} pixels, {} with depth, nearest dense depth {:.3} m; {} in range, {} after the radius filter, {} clusters, bud cluster {} points ({} given back by colour, {} of a split-off stem{}), {} after the voxel filter",
                        stats.pixels_box,
                        stats.pixels,
                        stats.valid,
                        stats.near_depth_m,
                        stats.in_range,
                        stats.after_radius,
                        stats.clusters,
                        stats.cluster_points,
                        stats.rescued,
                        stats.stem_joined,
                        if stats.occluder_skipped {
                            "; an occluder in front skipped"
                        } else {
                            ""
                        },
                        cloud.len()
                    );
                    outln!(
                        "time (median of {}): {:.0} us (passthrough {:.0}, radius {:.0}, dbscan {:.0}, choice {:.0}, voxel {:.0}){}",
                        runs.len(),
                        total_us,
                        times.passthrough_us,
                        times.radius_us,
                        times.dbscan_us,
                        times.choose_us,
                        times.voxel_us,
                        if cam.aligned {
                            String::new()
                        } else {
                            format!("; alignment {align_ms:.1} ms")
                        }
                    );
                }
            }
            Err(reason) => {
                if self.json {
                    outln!(
                        "{}",
                        serde_json::json!({"status": "no_cloud", "reason": reason.to_string()})
                    );
                } else {
                    outln!("no cloud: {reason}");
                }
            }
        }
        Ok(ExitCode::SUCCESS)
    }
}

/// A white rectangle outline.
fn draw_box(rgb: &mut [[u8; 3]], w: usize, h: usize, b: [f32; 4]) {
    let clamp = |v: f32, max: usize| (v.round().max(0.0) as usize).min(max - 1);
    let (x0, y0, x1, y1) = (
        clamp(b[0], w),
        clamp(b[1], h),
        clamp(b[2], w),
        clamp(b[3], h),
    );
    for x in x0..=x1 {
        rgb[y0 * w + x] = [255; 3];
        rgb[y1 * w + x] = [255; 3];
    }
    for y in y0..=y1 {
        rgb[y * w + x0] = [255; 3];
        rgb[y * w + x1] = [255; 3];
    }
}

#[derive(Args)]
pub struct RadiusCmd {
    /// Input cloud.
    input: PathBuf,
    /// Output cloud (binary PLY, kept points in input order).
    output: PathBuf,
    /// Radius, metres.
    #[arg(long)]
    radius: f64,
    /// Open3D's nb_points.
    #[arg(long = "min-points")]
    min_points: usize,
}

#[derive(Args)]
pub struct DbscanCmd {
    /// Input cloud.
    input: PathBuf,
    /// Neighbourhood radius, metres.
    #[arg(long)]
    eps: f64,
    /// Points (the point itself included) within eps that make a core point.
    #[arg(long = "min-points")]
    min_points: usize,
    /// Labels file: one integer per input point, in input order.
    #[arg(long)]
    labels: PathBuf,
}

#[derive(Args)]
pub struct VoxelCmd {
    /// Input cloud.
    input: PathBuf,
    /// Output cloud (binary PLY, ordered by cell).
    output: PathBuf,
    /// Cell edges "X,Y,Z", metres.
    #[arg(long, value_parser = super::parse_vec3)]
    size: [f32; 3],
    /// Cap on the output size: the grid grows until the cloud fits (0: no cap).
    #[arg(long = "max-points", default_value_t = 0)]
    max_points: usize,
}

impl CloudCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        match self {
            CloudCmd::Radius(c) => c.run(),
            CloudCmd::Dbscan(c) => c.run(),
            CloudCmd::Voxel(c) => c.run(),
            CloudCmd::Extract(c) => c.run(),
        }
    }
}

/// Reads a cloud whose every point must be finite (the neighbour filters need it).
fn read_finite(path: &Path) -> anyhow::Result<Vec<Point>> {
    let cloud = ply::read(path)?;
    if let Some(i) = cloud.first_non_finite() {
        anyhow::bail!(
            "{}: vertex {i} has a NaN or infinite coordinate {:?}",
            path.display(),
            cloud.points[i]
        );
    }
    Ok(cloud.points)
}

fn positive(name: &str, v: f64) -> anyhow::Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        anyhow::bail!("{name} must be a positive number of metres, got {v}")
    }
}

impl RadiusCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        positive("--radius", self.radius)?;
        let points = read_finite(&self.input)?;
        let (mut keep, mut out) = (Vec::new(), Vec::new());
        RadiusFilter::new().filter(&points, self.radius, self.min_points, &mut keep, &mut out);
        ply::write(&self.output, &out, None, WriteFormat::BinaryLe)?;
        outln!("kept {} of {} points", out.len(), points.len());
        Ok(ExitCode::SUCCESS)
    }
}

impl DbscanCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        positive("--eps", self.eps)?;
        let points = read_finite(&self.input)?;
        let mut labels = Vec::new();
        let clusters = Dbscan::new().run(&points, self.eps, self.min_points, &mut labels);
        let file = std::fs::File::create(&self.labels)
            .with_context(|| format!("cannot create {}", self.labels.display()))?;
        let mut w = std::io::BufWriter::new(file);
        for l in &labels {
            writeln!(w, "{l}")?;
        }
        w.flush()
            .with_context(|| format!("cannot write {}", self.labels.display()))?;
        let noise = labels.iter().filter(|&&l| l == NOISE).count();
        outln!(
            "{clusters} clusters, {noise} noise points of {}",
            points.len()
        );
        Ok(ExitCode::SUCCESS)
    }
}

impl VoxelCmd {
    fn run(self) -> anyhow::Result<ExitCode> {
        if let Some(c) = self.size.iter().find(|c| !c.is_finite() || **c <= 0.0) {
            anyhow::bail!("--size: every cell edge must be positive, got {c}");
        }
        let points = ply::read(&self.input)?.points;
        let mut out = Vec::new();
        let mut filter = VoxelFilter::new();
        if self.max_points == 0 {
            filter.filter(&points, self.size, &mut out);
            outln!("kept {} of {} points", out.len(), points.len());
        } else {
            let o = filter.filter_capped(&points, self.size, self.max_points, &mut out);
            outln!(
                "kept {} of {} points (cell {:?} m after {} growth rounds)",
                o.points_out,
                o.points_in,
                o.cell,
                o.growth_rounds
            );
        }
        ply::write(&self.output, &out, None, WriteFormat::BinaryLe)?;
        Ok(ExitCode::SUCCESS)
    }
}
