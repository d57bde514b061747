use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use serde_json::json;
use teabud::cloud::ply;
use teabud::pose::{Estimate, Method, PoseEstimator};

use super::PoseArgs;

#[derive(Args)]
pub struct PoseCmd {
    /// The bud's cloud (PLY, metres, camera frame).
    cloud: PathBuf,
    /// Estimator.
    #[arg(long, value_enum, default_value_t = Method::Opvsm)]
    method: Method,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Write the searched cloud as PLY, each point coloured by the graph element that owns
    /// it (v0 white, stem red, bud green, leaf blue; edges lighter), each vertex marked by a
    /// small yellow cross: for looking at a fit in any PLY viewer.
    #[arg(long = "save-ply", value_name = "OUT.ply")]
    save_ply: Option<PathBuf>,
    /// Write a picture of the fit as SVG: the searched cloud seen through the camera,
    /// coloured by owner, with the graph, the pose axes and the picking point.
    #[arg(long = "save-svg", value_name = "OUT.svg")]
    save_svg: Option<PathBuf>,
    #[command(flatten)]
    pose: PoseArgs,
}

/// The searched cloud coloured by owner, plus a small yellow cross at each vertex.
fn fit_picture(
    cloud: &[teabud::cloud::Point],
    e: &Estimate,
) -> (Vec<teabud::cloud::Point>, Vec<[u8; 3]>) {
    let mut pts = cloud.to_vec();
    let mut rgb = super::svg::owner_colours(cloud, e);
    for v in &e.vertices {
        for k in 0..3 {
            for step in [-2.0f32, -1.0, 1.0, 2.0] {
                let mut p = *v;
                p[k] += step * 0.0003;
                pts.push(p);
                rgb.push([255, 220, 0]);
            }
        }
    }
    (pts, rgb)
}

/// The JSON object of one estimate (the schema other tools read).
pub fn estimate_json(e: &Estimate, method: Method) -> serde_json::Value {
    let m = e.pose.rotation.matrix();
    let q = e.pose.quaternion();
    let v3 = |v: &nalgebra::Vector3<f64>| [v.x, v.y, v.z];
    json!({
        "method": method,
        "points_in": e.points_in,
        "points_used": e.points_used,
        "denoised": e.denoised,
        "voxel_cell": e.voxel.cell,
        "vertices": e.vertices.iter().collect::<Vec<_>>(),
        "origin": v3(&e.pose.origin),
        "rotation": [[m[(0, 0)], m[(0, 1)], m[(0, 2)]], [m[(1, 0)], m[(1, 1)], m[(1, 2)]], [m[(2, 0)], m[(2, 1)], m[(2, 2)]]],
        "quaternion": [q.w, q.i, q.j, q.k],
        "picking_point": v3(&e.picking_point),
        "loss": e.loss,
        "iterations": e.iterations,
        "searches": e.searches,
        "stop": e.stop,
        "truncated": e.truncated,
        "trimmed": e.trimmed,
        "stem_support": e.stem_support,
        "stem_hidden": e.stem_hidden,
        "elapsed_ms": e.elapsed.as_secs_f64() * 1e3,
    })
}

impl PoseCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let params = self.pose.params(self.method)?;
        let cloud = ply::read(&self.cloud)?;
        let mut estimator = PoseEstimator::new();
        let est = estimator
            .estimate(&cloud.points, &params)
            .with_context(|| format!("{}: no pose", self.cloud.display()))?;
        if let Some(out) = &self.save_ply {
            let (pts, rgb) = fit_picture(estimator.used_cloud(), &est);
            ply::write(out, &pts, Some(&rgb), ply::WriteFormat::BinaryLe)?;
        }
        if let Some(out) = &self.save_svg {
            let title = format!("teabud pose {}", self.cloud.display());
            std::fs::write(
                out,
                super::svg::fit_svg(estimator.used_cloud(), &est, &title),
            )
            .with_context(|| format!("writing {}", out.display()))?;
        }
        if self.json {
            outln!("{}", estimate_json(&est, self.method));
            return Ok(ExitCode::SUCCESS);
        }
        let o = est.pose.origin * 1e3;
        let z = est.pose.z();
        let x = est.pose.x();
        let pp = est.picking_point * 1e3;
        outln!(
            "cloud       {} ({} points, {} used)",
            self.cloud.display(),
            est.points_in,
            est.points_used
        );
        outln!("origin      [{:.1}, {:.1}, {:.1}] mm", o.x, o.y, o.z);
        outln!("Z (growth)  [{:.3}, {:.3}, {:.3}]", z.x, z.y, z.z);
        outln!("X (normal)  [{:.3}, {:.3}, {:.3}]", x.x, x.y, x.z);
        outln!("picking     [{:.1}, {:.1}, {:.1}] mm", pp.x, pp.y, pp.z);
        if let Some(l) = est.loss {
            outln!(
                "search      loss {:.6}, {} iterations in {} searches, {:?}{}",
                l,
                est.iterations,
                est.searches,
                est.stop.expect("opvsm has a stop"),
                if est.truncated { " (cut short)" } else { "" }
            );
        }
        outln!("time        {:.3} ms", est.elapsed.as_secs_f64() * 1e3);
        Ok(ExitCode::SUCCESS)
    }
}
