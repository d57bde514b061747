use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use teabud::cloud::{Point, ply};
use teabud::pose::loss;

#[derive(Args)]
pub struct LossCmd {
    /// The cloud (PLY), used as given: no filtering.
    cloud: PathBuf,
    /// Vertices v0..vn as "x,y,z;x,y,z;..", metres.
    #[arg(long)]
    vertices: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn parse_vertices(s: &str) -> anyhow::Result<Vec<Point>> {
    s.split(';')
        .filter(|t| !t.trim().is_empty())
        .enumerate()
        .map(|(i, t)| super::parse_vec3(t).map_err(|e| anyhow::anyhow!("--vertices: v{i}: {e}")))
        .collect()
}

impl LossCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let verts = parse_vertices(&self.vertices)?;
        let cloud = ply::read(&self.cloud)?;
        if let Some(i) = cloud.first_non_finite() {
            anyhow::bail!(
                "{}: point {i} has a NaN or infinite coordinate",
                self.cloud.display()
            );
        }
        let l = loss(&cloud.points, &verts).context("--vertices")?;
        if self.json {
            outln!("{}", serde_json::to_string(&l)?);
        } else {
            outln!("total {:.9}", l.total);
            outln!("ls    {:.9}", l.ls);
            outln!("lv    {:.9}", l.lv);
            outln!("le    {:.9}", l.le);
            outln!(
                "eta   {} (angle {}, length {})",
                l.eta,
                l.eta_angle,
                l.eta_length
            );
            outln!(
                "sets  vertices {:?}, edges {:?} of {} points",
                l.vertex_sets,
                l.edge_sets,
                l.points
            );
        }
        Ok(ExitCode::SUCCESS)
    }
}
