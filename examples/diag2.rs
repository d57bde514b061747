use teabud::cloud::{VoxelFilter, dist2, ply, voxel};
use teabud::eval::GroundTruth;
use teabud::pose::*;
fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let gt: GroundTruth =
        serde_json::from_str(&std::fs::read_to_string(dir.join("gt.json")).unwrap()).unwrap();
    let mut vf = VoxelFilter::new();
    let mut s = Searcher::new();
    for c in gt.clouds.iter().take(15) {
        let pts = ply::read(dir.join(&c.file)).unwrap().points;
        let mut cl = Vec::new();
        vf.filter_capped(&pts, voxel::PAPER_CELL, 800, &mut cl);
        let truth = c.pose().unwrap();
        let tv = [c.v0, c.v1, c.v2, c.v3];
        let axes = pca::principal_axes(&cl);
        let starts = init::initial_sets(&cl, &axes, 3, init::Init::Tips);
        let lim = SearchLimits {
            k: 12,
            max_iterations: 100000,
            deadline: None,
        };
        let gi: Vec<u32> = tv
            .iter()
            .map(|v| {
                (0..cl.len())
                    .min_by(|&a, &b| dist2(&cl[a], v).total_cmp(&dist2(&cl[b], v)))
                    .unwrap() as u32
            })
            .collect();
        let og = s.search(&cl, &gi, &lim, 0);
        print!("{} gt L={:.4} |", c.file, og.loss);
        for st in &starts {
            let tipd: Vec<String> = st
                .iter()
                .zip(tv.iter())
                .map(|(&i, v)| format!("{:.0}", dist2(&cl[i as usize], v).sqrt() * 1e3))
                .collect();
            let o = s.search(&cl, st, &lim, 0);
            let ov: Vec<_> = o.vertices.iter().map(|&i| cl[i as usize]).collect();
            let d = Deviation::between(&Pose::from_vertices(&ov).unwrap(), &truth);
            print!(
                " start[{}] -> L={:.4} z={:.0} o={:.1} it={} |",
                tipd.join(","),
                o.loss,
                d.z_deg,
                d.origin_m * 1e3,
                o.iterations
            );
        }
        println!();
    }
}
