use teabud::cloud::{VoxelFilter, dist2, ply, voxel};
use teabud::eval::GroundTruth;
use teabud::pose::*;
fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let gt: GroundTruth =
        serde_json::from_str(&std::fs::read_to_string(dir.join("gt.json")).unwrap()).unwrap();
    let mut vf = VoxelFilter::new();
    let mut s = Searcher::new();
    let mut ob = Vec::new();
    let mut cnt = [0usize; 5];
    let n = gt.clouds.len().min(200);
    let lim = SearchLimits {
        k: 12,
        max_iterations: 100000,
        deadline: None,
    };
    let mut judge = |cl: &[teabud::cloud::Point], idx: &[u32], truth: &Pose| {
        let mut v: Vec<_> = idx.iter().map(|&i| cl[i as usize]).collect();
        refine::stem_first(cl, &mut v, [0.0, -1.0, 0.0], &mut ob);
        Deviation::between(&Pose::from_vertices(&v).unwrap(), truth)
    };
    let mut lowers = 0;
    for c in gt.clouds.iter().take(n) {
        let pts = ply::read(dir.join(&c.file)).unwrap().points;
        let mut cl = Vec::new();
        vf.filter_capped(&pts, voxel::PAPER_CELL, 800, &mut cl);
        let truth = c.pose().unwrap();
        let tv = [c.v0, c.v1, c.v2, c.v3];
        let gi: Vec<u32> = tv
            .iter()
            .map(|v| {
                (0..cl.len())
                    .min_by(|&a, &b| dist2(&cl[a], v).total_cmp(&dist2(&cl[b], v)))
                    .unwrap() as u32
            })
            .collect();
        let og = s.search(&cl, &gi, &lim, 0);
        let axes = pca::principal_axes(&cl);
        let st = init::initial_sets(&cl, &axes, 3, init::Init::Geodesic);
        let o = s.search(&cl, &st[0], &lim, 0);
        let d = [
            judge(&cl, &gi, &truth),
            judge(&cl, &og.vertices, &truth),
            judge(&cl, &st[0], &truth),
            judge(&cl, &o.vertices, &truth),
        ];
        for i in 0..4 {
            cnt[i] += d[i].correct() as usize;
        }
        if og.loss < o.loss - 1e-9 {
            lowers += 1;
        }
        if std::env::var("V").is_ok() && !d[3].correct() {
            let td: Vec<String> = st[0]
                .iter()
                .zip(tv.iter())
                .map(|(&i, v)| format!("{:.0}", dist2(&cl[i as usize], v).sqrt() * 1e3))
                .collect();
            println!(
                "{} pts {} init-dist [{}] gtsearch L={:.4} z={:.0} o={:.1} | geo L={:.4} z={:.0} o={:.1}",
                c.file,
                cl.len(),
                td.join(","),
                og.loss,
                d[1].z_deg,
                d[1].origin_m * 1e3,
                o.loss,
                d[3].z_deg,
                d[3].origin_m * 1e3
            );
        }
    }
    println!(
        "n={n}: gt-vertices {} gt-search {} geo-init {} geo-search {} ; gt-search lower loss {lowers}",
        cnt[0], cnt[1], cnt[2], cnt[3]
    );
}
