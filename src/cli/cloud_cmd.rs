//! `teabud cloud ...`: the extraction filters one at a time on PLY files, for tuning their
//! parameters and for comparing them with other tools (Open3D).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Subcommand};
use teabud::cloud::dbscan::{Dbscan, NOISE};
use teabud::cloud::ply::{self, WriteFormat};
use teabud::cloud::radius::RadiusFilter;
use teabud::cloud::{Point, VoxelFilter};

#[derive(Subcommand)]
pub enum CloudCmd {
    /// Radius outlier filter (Open3D's remove_radius_outlier): keep points with more than
    /// --min-points points, themselves included, strictly within --radius.
    Radius(RadiusCmd),
    /// DBSCAN (Open3D's cluster_dbscan): one label per input point, -1 for noise.
    Dbscan(DbscanCmd),
    /// The voxel filter: per occupied cell the point nearest the cell centre.
    Voxel(VoxelCmd),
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
        println!("kept {} of {} points", out.len(), points.len());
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
        println!(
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
            println!("kept {} of {} points", out.len(), points.len());
        } else {
            let o = filter.filter_capped(&points, self.size, self.max_points, &mut out);
            println!(
                "kept {} of {} points (cell {:?} m after {} growth rounds)",
                o.points_out, o.points_in, o.cell, o.growth_rounds
            );
        }
        ply::write(&self.output, &out, None, WriteFormat::BinaryLe)?;
        Ok(ExitCode::SUCCESS)
    }
}
