//! The geometry of a BL1 shoot ("one bud and one leaf"), in a local frame in millimetres.
//!
//! Local frame: origin at the bifurcation v0, +z the growth direction; the bud leans towards
//! +x and the leaf towards -x, so the bud-leaf plane is near the local x-z plane. Sizes
//! follow measurements of Longjing 43 style BL1 shoots: bud 15-30 mm long and 4-7 mm thick,
//! leaf blade 25-45 mm by 10-20 mm on a 2-4 mm petiole, the leaf opening 30-70 degrees from
//! the stem and the bud 5-25 degrees; 8-25 mm of stem below the bifurcation is in view.

use nalgebra::Vector3;
use rand::Rng;

/// Which part of the shoot a surface sample belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The stem below the bifurcation.
    Stem,
    /// The bud.
    Bud,
    /// The leaf's petiole and blade.
    Leaf,
}

/// One random BL1 shoot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shoot {
    /// Visible stem length below v0, mm.
    pub stem_len: f64,
    /// Stem radius, mm.
    pub stem_r: f64,
    /// Unit bud axis.
    pub bud_dir: Vector3<f64>,
    /// Bud length, mm.
    pub bud_len: f64,
    /// Largest bud radius, mm.
    pub bud_r: f64,
    /// Unit leaf midrib direction.
    pub leaf_dir: Vector3<f64>,
    /// Petiole length, mm.
    pub petiole_len: f64,
    /// Blade length, mm.
    pub leaf_len: f64,
    /// Blade width, mm.
    pub leaf_width: f64,
    /// Unit across-blade direction.
    pub leaf_side: Vector3<f64>,
    /// Cross curl of the blade, 1/mm (height = curl * u^2).
    pub leaf_curl: f64,
    /// Bend of the midrib: tip offset along the blade normal as a share of its length.
    pub leaf_bend: f64,
}

fn u(rng: &mut impl Rng, a: f64, b: f64) -> f64 {
    rng.random_range(a..b)
}

impl Shoot {
    /// A random shoot.
    pub fn random(rng: &mut impl Rng) -> Self {
        let bud_tilt = u(rng, 5.0, 25.0).to_radians();
        let bud_out = u(rng, -8.0, 8.0).to_radians();
        let bud_dir = Vector3::new(
            bud_tilt.sin(),
            bud_tilt.sin() * bud_out.tan(),
            bud_tilt.cos(),
        )
        .normalize();
        let leaf_tilt = u(rng, 30.0, 70.0).to_radians();
        let leaf_out = u(rng, -10.0, 10.0).to_radians();
        let leaf_dir = Vector3::new(
            -leaf_tilt.sin(),
            leaf_tilt.sin() * leaf_out.tan(),
            leaf_tilt.cos(),
        )
        .normalize();
        // The blade spreads across the bud-leaf plane (its face towards the axis), rolled.
        let side0 = Vector3::y();
        let side0 = (side0 - leaf_dir * side0.dot(&leaf_dir)).normalize();
        let roll = u(rng, -30.0, 30.0).to_radians();
        let other = leaf_dir.cross(&side0);
        let leaf_side = side0 * roll.cos() + other * roll.sin();
        Self {
            stem_len: u(rng, 8.0, 25.0),
            stem_r: u(rng, 0.8, 1.5),
            bud_dir,
            bud_len: u(rng, 15.0, 30.0),
            bud_r: u(rng, 2.0, 3.5),
            leaf_dir,
            petiole_len: u(rng, 2.0, 4.0),
            leaf_len: u(rng, 25.0, 45.0),
            leaf_width: u(rng, 10.0, 20.0),
            leaf_side,
            leaf_curl: u(rng, 0.0, 0.03),
            leaf_bend: u(rng, -0.15, 0.15),
        }
    }

    fn leaf_normal(&self) -> Vector3<f64> {
        self.leaf_dir.cross(&self.leaf_side)
    }

    /// v0..v3 in the local frame, mm: bifurcation, stem end, bud tip, leaf tip.
    pub fn vertices(&self) -> [Vector3<f64>; 4] {
        let base = self.leaf_dir * self.petiole_len;
        [
            Vector3::zeros(),
            Vector3::new(0.0, 0.0, -self.stem_len),
            self.bud_dir * self.bud_len,
            base + self.leaf_dir * self.leaf_len
                + self.leaf_normal() * (self.leaf_bend * self.leaf_len),
        ]
    }

    /// Surface samples no further apart than `h` mm, with their part.
    pub fn sample(&self, h: f64, out: &mut Vec<(Vector3<f64>, Part)>) {
        out.clear();
        // Stem: a cylinder along -z.
        tube(
            out,
            Part::Stem,
            Vector3::new(0.0, 0.0, -self.stem_len),
            Vector3::z(),
            self.stem_len,
            h,
            |_| self.stem_r,
        );
        // Bud: a spindle, widest near its lower third, pointed at the tip.
        let (br, sr) = (self.bud_r, self.stem_r);
        tube(
            out,
            Part::Bud,
            Vector3::zeros(),
            self.bud_dir,
            self.bud_len,
            h,
            |t| {
                (br * (std::f64::consts::PI * (0.15 + 0.85 * t)).sin().powf(0.8))
                    .max(sr * (1.0 - t))
            },
        );
        // Petiole.
        tube(
            out,
            Part::Leaf,
            Vector3::zeros(),
            self.leaf_dir,
            self.petiole_len,
            h,
            |_| 0.6,
        );
        // Blade.
        let base = self.leaf_dir * self.petiole_len;
        let nrm = self.leaf_normal();
        let ns = (self.leaf_len / h).ceil() as usize + 1;
        for i in 0..ns {
            let s = i as f64 / (ns - 1) as f64;
            let half = 0.5 * self.leaf_width * (std::f64::consts::PI * s).sin().powf(0.6);
            let nu = ((2.0 * half) / h).ceil() as usize + 1;
            for j in 0..nu {
                let uu = if nu == 1 {
                    0.0
                } else {
                    -half + 2.0 * half * j as f64 / (nu - 1) as f64
                };
                let p = base
                    + self.leaf_dir * (s * self.leaf_len)
                    + self.leaf_side * uu
                    + nrm * (self.leaf_curl * uu * uu + self.leaf_bend * self.leaf_len * s * s);
                out.push((p, Part::Leaf));
            }
        }
    }
}

/// Samples a tube from `start` along unit `dir` for `len` mm with radius `r(t)`, t in [0, 1].
fn tube(
    out: &mut Vec<(Vector3<f64>, Part)>,
    part: Part,
    start: Vector3<f64>,
    dir: Vector3<f64>,
    len: f64,
    h: f64,
    r: impl Fn(f64) -> f64,
) {
    let a = if dir.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = (a - dir * a.dot(&dir)).normalize();
    let e2 = dir.cross(&e1);
    let nl = (len / h).ceil() as usize + 1;
    for i in 0..nl {
        let t = i as f64 / (nl - 1) as f64;
        let rad = r(t);
        let nc = ((std::f64::consts::TAU * rad / h).ceil() as usize).max(3);
        for j in 0..nc {
            let th = std::f64::consts::TAU * j as f64 / nc as f64;
            out.push((
                start + dir * (t * len) + (e1 * th.cos() + e2 * th.sin()) * rad,
                part,
            ));
        }
    }
}
