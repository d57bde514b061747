//! Judging the pipeline against ground truth, split by what is scored: poses on clouds
//! ([`pose`]), extraction ([`extract`]), whole replays ([`replay`]), verification
//! ([`verify`]); [`truth`] is the detector that returns the true boxes.

pub mod extract;
pub mod pose;
pub mod replay;
pub mod track;
pub mod truth;
pub mod verify;

pub use extract::*;
pub use pose::*;
pub use replay::*;
pub use track::*;
pub use truth::*;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::Point;
    use crate::pose::{Deviation, Pose};

    /// A shoot at 0.3 m (stem down the image 15 mm, bud up, leaf to the side) and a cloud
    /// along its segments, 1 mm apart, the stem's points first.
    fn shoot() -> ([Point; 4], Vec<Point>) {
        let v = [
            [0.0, 0.0, 0.3],
            [0.0, 0.015, 0.3],
            [0.003, -0.02, 0.3],
            [-0.025, -0.015, 0.3],
        ];
        let mut cloud = Vec::new();
        for end in [v[1], v[2], v[3]] {
            for k in 1..=25 {
                let t = k as f32 / 25.0;
                cloud.push([0, 1, 2].map(|i| v[0][i] + (end[i] - v[0][i]) * t));
            }
        }
        (v, cloud)
    }

    fn dev(z_deg: f64, origin_m: f64) -> Deviation {
        Deviation {
            z_deg,
            origin_m,
            plane_deg: 0.0,
            x_same_side: true,
        }
    }

    #[test]
    fn wrong_poses_are_told_apart_by_what_the_cloud_holds() {
        let (v, cloud) = shoot();
        let miss = |c: &[Point], d: Option<Deviation>| classify_miss(c, &v, d.as_ref());
        assert_eq!(miss(&cloud, Some(dev(3.0, 0.002))), None);
        assert_eq!(miss(&cloud, None), Some(PoseMiss::NoPose));
        assert_eq!(miss(&cloud, Some(dev(30.0, 0.002))), Some(PoseMiss::ZOff));
        assert_eq!(
            miss(&cloud, Some(dev(5.0, 0.008))),
            Some(PoseMiss::OriginOff)
        );
        // Without the stem's 25 points (only the bud's and the leaf's near v0 stay).
        assert_eq!(
            miss(&cloud[25..], Some(dev(5.0, 0.008))),
            Some(PoseMiss::NoStem)
        );
        // Half the cloud a piece 5 cm beside the shoot.
        let mut mixed = cloud.clone();
        mixed.extend(cloud.iter().map(|p| [p[0] + 0.05, p[1], p[2]]));
        assert_eq!(miss(&mixed, Some(dev(30.0, 0.002))), Some(PoseMiss::Mixed));
        // All of it there.
        assert_eq!(
            miss(&mixed[cloud.len()..], Some(dev(30.0, 0.002))),
            Some(PoseMiss::WrongPiece)
        );
    }

    #[test]
    fn the_breakdown_counts_only_when_clouds_are_given() {
        let (v, cloud) = shoot();
        let truth = SceneTruth {
            classes: vec!["bl1".into()],
            frames: vec![SceneTruthFrame {
                seq: 0,
                up: [0.0, -1.0, 0.0],
                buds: vec![SceneTruthBud {
                    id: Some(1),
                    class: 0,
                    bbox: [10.0, 10.0, 50.0, 50.0],
                    visible: 1.0,
                    vertices: v,
                }],
            }],
        };
        let right = Pose::from_vertices(&v).unwrap();
        let tilted = Pose::from_axes(right.origin, right.z() + right.x(), right.x()).unwrap();
        fn frame(pose: Pose, c: Option<&[Point]>) -> Vec<(u64, Vec<ScoredDetection<'_>>)> {
            vec![(0, vec![([10.0, 10.0, 50.0, 50.0], 0.9, Some(pose), c)])]
        }
        let none = score_replay(&truth, &frame(tilted, None), 0.3);
        assert_eq!((none.misses, none.wrong_poses), (None, None));
        let score = score_replay(&truth, &frame(tilted, Some(&cloud)), 0.3);
        let m = score.misses.unwrap();
        assert_eq!((m.correct, m.z_off), (0, 1));
        let w = &score.wrong_poses.unwrap()[0];
        assert_eq!((w.seq, w.miss), (0, PoseMiss::ZOff));
        assert!((w.z_deg.unwrap() - 45.0).abs() < 1e-9 && w.origin_mm.unwrap() < 1e-9);
        let score = score_replay(&truth, &frame(right, Some(&cloud)), 0.3);
        assert_eq!(score.misses.unwrap().correct, 1);
        assert_eq!(score.wrong_poses, Some(vec![]));
    }

    #[test]
    fn percentiles() {
        let v = [5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(percentile(&v, 0.5), 3.0);
        assert_eq!(percentile(&v, 0.9), 5.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert!(percentile(&[], 0.5).is_nan());
    }

    #[test]
    fn gt_schema_round_trip() {
        let j = r#"{"units":"m","clouds":[{"file":"a.ply","v0":[0,0,0.3],"v1":[0,0.01,0.3],"v2":[0.01,-0.01,0.3],"v3":[-0.01,-0.01,0.31]}]}"#;
        let g: GroundTruth = serde_json::from_str(j).unwrap();
        assert_eq!(g.clouds[0].file, "a.ply");
        assert!(g.clouds[0].pose().is_some());
        let back: GroundTruth = serde_json::from_str(&serde_json::to_string(&g).unwrap()).unwrap();
        assert_eq!(back, g);
    }
}
