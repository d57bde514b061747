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
    #[command(flatten)]
    pose: PoseArgs,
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
        "elapsed_ms": e.elapsed.as_secs_f64() * 1e3,
    })
}

impl PoseCmd {
    pub fn run(self) -> anyhow::Result<ExitCode> {
        let params = self.pose.params(self.method)?;
        let cloud = ply::read(&self.cloud)?;
        let est = PoseEstimator::new()
            .estimate(&cloud.points, &params)
            .with_context(|| format!("{}: no pose", self.cloud.display()))?;
        if self.json {
            println!("{}", estimate_json(&est, self.method));
            return Ok(ExitCode::SUCCESS);
        }
        let o = est.pose.origin * 1e3;
        let z = est.pose.z();
        let x = est.pose.x();
        let pp = est.picking_point * 1e3;
        println!(
            "cloud       {} ({} points, {} used)",
            self.cloud.display(),
            est.points_in,
            est.points_used
        );
        println!("origin      [{:.1}, {:.1}, {:.1}] mm", o.x, o.y, o.z);
        println!("Z (growth)  [{:.3}, {:.3}, {:.3}]", z.x, z.y, z.z);
        println!("X (normal)  [{:.3}, {:.3}, {:.3}]", x.x, x.y, x.z);
        println!("picking     [{:.1}, {:.1}, {:.1}] mm", pp.x, pp.y, pp.z);
        if let Some(l) = est.loss {
            println!(
                "search      loss {:.6}, {} iterations in {} searches, {:?}{}",
                l,
                est.iterations,
                est.searches,
                est.stop.expect("opvsm has a stop"),
                if est.truncated { " (cut short)" } else { "" }
            );
        }
        println!("time        {:.3} ms", est.elapsed.as_secs_f64() * 1e3);
        Ok(ExitCode::SUCCESS)
    }
}
