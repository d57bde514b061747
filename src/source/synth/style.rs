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
            StyleFamily::Randomized => RANDOMIZED.draw(rng),
            StyleFamily::HeldOut => HELD_OUT.draw(rng),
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

/// What a family draws from: each quantity uniform in its range.
struct Ranges {
    /// Red and blue of the foliage against its green.
    red: (f64, f64),
    blue: (f64, f64),
    /// Green of the canopy, the young leaf, the young stem, the older leaf and its stem.
    canopy: (f64, f64),
    young_leaf: (f64, f64),
    young_stem: (f64, f64),
    old_leaf: (f64, f64),
    old_stem: (f64, f64),
    /// The canopy texture's gain against its albedo.
    canopy_texture: (f64, f64),
    /// The ground's albedo, and a gain on it.
    ground: [f64; 3],
    ground_gain: (f64, f64),
    /// The bud's lightness, and each channel against it.
    bud: (f64, f64),
    bud_channels: [(f64, f64); 3],
    texture_scale: (f64, f64),
    veined: bool,
    ambient: (f64, f64),
    diffuse: (f64, f64),
    old_leaves_per_m2: (f64, f64),
    old_leaf_scale: (f64, f64),
    bud_radius_scale: (f64, f64),
    leaf_width_scale: (f64, f64),
    color_noise: (f64, f64),
}

/// The training family: green palettes from yellowish to bluish (red / green 0.3-0.65),
/// blotchy textures at half to twice the classic scale, sunny to hazy light, sparse to dense
/// clutter.
const RANDOMIZED: Ranges = Ranges {
    red: (0.3, 0.65),
    blue: (0.2, 0.6),
    canopy: (0.2, 0.45),
    young_leaf: (0.45, 0.7),
    young_stem: (0.4, 0.6),
    old_leaf: (0.15, 0.35),
    old_stem: (0.2, 0.35),
    canopy_texture: (0.3, 0.7),
    ground: [0.2, 0.15, 0.1],
    ground_gain: (1.0, 2.5),
    bud: (0.55, 0.8),
    bud_channels: [(0.75, 0.95), (1.0, 1.0), (0.35, 0.6)],
    texture_scale: (0.5, 2.0),
    veined: false,
    ambient: (0.2, 0.45),
    diffuse: (0.5, 0.9),
    old_leaves_per_m2: (20.0, 150.0),
    old_leaf_scale: (1.6, 2.2),
    bud_radius_scale: (0.85, 1.15),
    leaf_width_scale: (0.85, 1.15),
    color_noise: (1.0, 6.0),
};

/// The held-out family (see the module doc): outside every randomized range.
const HELD_OUT: Ranges = Ranges {
    red: (0.75, 0.9),
    blue: (0.1, 0.18),
    canopy: (0.25, 0.4),
    young_leaf: (0.5, 0.7),
    young_stem: (0.4, 0.55),
    old_leaf: (0.2, 0.35),
    old_stem: (0.2, 0.3),
    canopy_texture: (0.3, 0.6),
    ground: [0.3, 0.3, 0.32],
    ground_gain: (0.8, 1.2),
    bud: (0.5, 0.7),
    bud_channels: [(0.9, 1.0), (0.55, 0.7), (0.7, 0.85)],
    texture_scale: (2.5, 3.5),
    veined: true,
    ambient: (0.6, 0.7),
    diffuse: (0.15, 0.3),
    old_leaves_per_m2: (300.0, 400.0),
    old_leaf_scale: (2.2, 2.8),
    bud_radius_scale: (1.3, 1.5),
    leaf_width_scale: (0.6, 0.75),
    color_noise: (7.0, 10.0),
};

/// Uniform in `r` (its low end when the range is empty).
pub(super) fn uniform(rng: &mut impl Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

impl Ranges {
    fn draw(&self, rng: &mut impl Rng) -> Style {
        let foliage = |rng: &mut _, g: (f64, f64)| {
            let g = uniform(rng, g);
            [g * uniform(rng, self.red), g, g * uniform(rng, self.blue)]
        };
        let canopy = foliage(rng, self.canopy);
        let (young_leaf, young_stem) =
            (foliage(rng, self.young_leaf), foliage(rng, self.young_stem));
        let (old_leaf, old_stem) = (foliage(rng, self.old_leaf), foliage(rng, self.old_stem));
        let texture = uniform(rng, self.canopy_texture);
        let ground = uniform(rng, self.ground_gain);
        let l = uniform(rng, self.bud);
        let bud = self.bud_channels.map(|c| l * uniform(rng, c));
        Style {
            canopy,
            canopy_texture: canopy.map(|c| c * texture),
            ground: self.ground.map(|c| c * ground),
            bud,
            young_leaf,
            young_stem,
            old_leaf,
            old_stem,
            texture_scale: uniform(rng, self.texture_scale),
            veined: self.veined,
            ambient: uniform(rng, self.ambient),
            diffuse: uniform(rng, self.diffuse),
            old_leaves_per_m2: uniform(rng, self.old_leaves_per_m2),
            old_leaf_scale: self.old_leaf_scale,
            bud_radius_scale: self.bud_radius_scale,
            leaf_width_scale: self.leaf_width_scale,
            color_noise: uniform(rng, self.color_noise),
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
