//! How a rendered tea field looks: colours, texture, lighting, clutter and shoot shapes, as
//! one [`Style`] per recording.
//!
//! Three families ([`StyleFamily`]):
//! - **classic**: the renderer's original look, one fixed style (the shipped sample);
//! - **randomized**: every recording draws its own style (domain randomization for training
//!   a detector, so that no colour, texture, light or clutter level is a cue for a bud);
//! - **held-out**: a family no randomized style comes near on any axis, for measuring how a
//!   detector trained on the others generalizes: an olive-yellow palette with purple-tinged
//!   buds (as anthocyanin-rich cultivars grow them), veined leaf texture, overcast light
//!   (strong ambient, weak sun), a canopy of touching mature leaves (4-6 times the clutter,
//!   blades 2.2-2.8 times a young leaf), stout buds and narrow young leaves.
//!
//! Each randomized range and the held-out range of the same quantity are disjoint.

use rand::Rng;
use serde::{Deserialize, Serialize};

/// Which family a recording's style is drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum StyleFamily {
    /// The original look.
    #[default]
    Classic,
    /// A style drawn per recording from the training family.
    Randomized,
    /// A style drawn per recording from the held-out family.
    HeldOut,
}

/// The look of one recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Style {
    /// Canopy albedo at texture 0, and its gain per unit of texture.
    pub canopy: [f64; 3],
    /// Canopy albedo gain per unit of texture.
    pub canopy_texture: [f64; 3],
    /// Ground albedo.
    pub ground: [f64; 3],
    /// Albedo of a BL1 bud.
    pub bud: [f64; 3],
    /// Albedo of a BL1 shoot's leaf.
    pub young_leaf: [f64; 3],
    /// Albedo of a BL1 shoot's stem.
    pub young_stem: [f64; 3],
    /// Albedo of an older leaf's blade.
    pub old_leaf: [f64; 3],
    /// Albedo of an older leaf's stem.
    pub old_stem: [f64; 3],
    /// Spatial frequency of the textures (1: the classic).
    pub texture_scale: f64,
    /// Veined texture (stripes along the world's x and y) instead of the classic blotches.
    pub veined: bool,
    /// Light: shade = ambient + diffuse * |n . sun|.
    pub ambient: f64,
    /// Light: the sun's share.
    pub diffuse: f64,
    /// Older leaves per square metre of canopy.
    pub old_leaves_per_m2: f64,
    /// Blade size of an older leaf against a young one (uniform in the range).
    pub old_leaf_scale: (f64, f64),
    /// Bud radius against the shoot generator's (uniform in the range).
    pub bud_radius_scale: (f64, f64),
    /// Young leaf width against the shoot generator's (uniform in the range).
    pub leaf_width_scale: (f64, f64),
    /// Colour sensor noise, grey levels (one sigma).
    pub color_noise: f64,
}

impl Style {
    /// The renderer's original look.
    pub const CLASSIC: Style = Style {
        canopy: [0.16, 0.34, 0.10],
        canopy_texture: [0.10, 0.16, 0.06],
        ground: [0.36, 0.28, 0.20],
        bud: [0.62, 0.70, 0.36],
        young_leaf: [0.36, 0.60, 0.18],
        young_stem: [0.45, 0.55, 0.25],
        old_leaf: [0.14, 0.30, 0.09],
        old_stem: [0.28, 0.30, 0.14],
        texture_scale: 1.0,
        veined: false,
        ambient: 0.35,
        diffuse: 0.75,
        old_leaves_per_m2: 60.0,
        old_leaf_scale: (1.6, 2.2),
        bud_radius_scale: (1.0, 1.0),
        leaf_width_scale: (1.0, 1.0),
        color_noise: 2.0,
    };

    /// A style of `family` (CLASSIC for the classic one), drawn from `rng`.
    pub fn draw(family: StyleFamily, rng: &mut impl Rng) -> Style {
        match family {
            StyleFamily::Classic => Self::CLASSIC,
            StyleFamily::Randomized => Self::randomized(rng),
            StyleFamily::HeldOut => Self::held_out(rng),
        }
    }

    /// The training family: green palettes from yellowish to bluish (red / green 0.3-0.65),
    /// blotchy textures at half to twice the classic scale, sunny to hazy light, sparse to
    /// dense clutter.
    fn randomized(rng: &mut impl Rng) -> Style {
        let green = |rng: &mut dyn rand::RngCore, v: (f64, f64)| {
            let g = rng.random_range(v.0..v.1);
            [
                g * rng.random_range(0.3..0.65),
                g,
                g * rng.random_range(0.2..0.6),
            ]
        };
        let canopy = green(rng, (0.2, 0.45));
        Style {
            canopy,
            canopy_texture: canopy.map(|c| c * rng.random_range(0.3..0.7)),
            ground: [0.2, 0.15, 0.1].map(|c: f64| c * rng.random_range(1.0..2.5)),
            bud: {
                let l = rng.random_range(0.55..0.8);
                [
                    l * rng.random_range(0.75..0.95),
                    l,
                    l * rng.random_range(0.35..0.6),
                ]
            },
            young_leaf: green(rng, (0.45, 0.7)),
            young_stem: green(rng, (0.4, 0.6)),
            old_leaf: green(rng, (0.15, 0.35)),
            old_stem: green(rng, (0.2, 0.35)),
            texture_scale: rng.random_range(0.5..2.0),
            veined: false,
            ambient: rng.random_range(0.2..0.45),
            diffuse: rng.random_range(0.5..0.9),
            old_leaves_per_m2: rng.random_range(20.0..150.0),
            old_leaf_scale: (1.6, 2.2),
            bud_radius_scale: (0.85, 1.15),
            leaf_width_scale: (0.85, 1.15),
            color_noise: rng.random_range(1.0..6.0),
        }
    }

    /// The held-out family (see the module doc): outside every randomized range.
    fn held_out(rng: &mut impl Rng) -> Style {
        let olive = |rng: &mut dyn rand::RngCore, v: (f64, f64)| {
            let g = rng.random_range(v.0..v.1);
            [
                g * rng.random_range(0.75..0.9),
                g,
                g * rng.random_range(0.1..0.18),
            ]
        };
        let canopy = olive(rng, (0.25, 0.4));
        Style {
            canopy,
            canopy_texture: canopy.map(|c| c * rng.random_range(0.3..0.6)),
            ground: [0.3, 0.3, 0.32].map(|c: f64| c * rng.random_range(0.8..1.2)),
            bud: {
                let l = rng.random_range(0.5..0.7);
                [
                    l * rng.random_range(0.9..1.0),
                    l * rng.random_range(0.55..0.7),
                    l * rng.random_range(0.7..0.85),
                ]
            },
            young_leaf: olive(rng, (0.5, 0.7)),
            young_stem: olive(rng, (0.4, 0.55)),
            old_leaf: olive(rng, (0.2, 0.35)),
            old_stem: olive(rng, (0.2, 0.3)),
            texture_scale: rng.random_range(2.5..3.5),
            veined: true,
            ambient: rng.random_range(0.6..0.7),
            diffuse: rng.random_range(0.15..0.3),
            old_leaves_per_m2: rng.random_range(300.0..400.0),
            old_leaf_scale: (2.2, 2.8),
            bud_radius_scale: (1.3, 1.5),
            leaf_width_scale: (0.6, 0.75),
            color_noise: rng.random_range(7.0..10.0),
        }
    }

    /// The texture in 0..1 at world position `p`.
    pub fn texture(&self, p: &nalgebra::Vector3<f64>) -> f64 {
        let p = p * self.texture_scale;
        if self.veined {
            // Fine parallel veins crossing coarser ones.
            let a = (p.x * 400.0 + (p.y * 35.0).sin() * 2.0).sin();
            let b = (p.y * 90.0 + p.x * 20.0).sin();
            0.5 + 0.35 * a * a.abs() + 0.15 * b
        } else {
            let a = (p.x * 230.0).sin() * (p.y * 190.0 + p.z * 50.0).sin();
            let b = (p.x * 61.0 + p.y * 47.0).sin() * (p.z * 83.0 + p.x * 17.0).cos();
            0.5 + 0.3 * a + 0.2 * b
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// No randomized style comes near the held-out family: on each quantity the ranges seen
    /// over many draws do not overlap.
    #[test]
    fn the_held_out_family_lies_outside_every_randomized_style() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let draws = |f: StyleFamily, rng: &mut rand_chacha::ChaCha8Rng| {
            (0..500).map(|_| Style::draw(f, rng)).collect::<Vec<_>>()
        };
        let (train, held) = (
            draws(StyleFamily::Randomized, &mut rng),
            draws(StyleFamily::HeldOut, &mut rng),
        );
        let range = |v: &[Style], f: fn(&Style) -> f64| {
            v.iter()
                .map(f)
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                    (a.min(x), b.max(x))
                })
        };
        type Quantity = (&'static str, fn(&Style) -> f64);
        let quantities: [Quantity; 7] = [
            ("leaf red/green", |s| s.young_leaf[0] / s.young_leaf[1]),
            ("bud blue/green", |s| s.bud[2] / s.bud[1]),
            ("texture scale", |s| s.texture_scale),
            ("ambient", |s| s.ambient),
            ("clutter", |s| s.old_leaves_per_m2),
            ("bud radius", |s| s.bud_radius_scale.0),
            ("noise", |s| s.color_noise),
        ];
        for (name, f) in quantities {
            let (a, b) = (range(&train, f), range(&held, f));
            assert!(a.1 < b.0 || b.1 < a.0, "{name}: {a:?} overlaps {b:?}");
        }
        assert!(held.iter().all(|s| s.veined) && train.iter().all(|s| !s.veined));
    }
}
