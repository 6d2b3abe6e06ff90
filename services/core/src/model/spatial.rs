//! Spatial algebra (Featherstone / Pinocchio conventions) on fixed-size nalgebra types.
//!
//! * [`SE3`] `aMb` maps coordinates in frame b to frame a: `p_a = rot * p_b + trans`.
//! * [`Motion`] is a twist `[v; w]` (linear first, as Pinocchio), [`Force`] a wrench `[f; n]`.
//! * [`Inertia`] is a rigid-body spatial inertia stored as (mass, first moment `h = m c`,
//!   rotational inertia about the frame origin). That form makes sums of bodies a plain
//!   addition and keeps the product with a twist cheap (no 6×6 matrix in the hot loops).
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

/// Skew-symmetric matrix `[v]×` such that `[v]× u = v × u`.
#[inline]
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Rigid transform `aMb`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SE3 {
    pub rot: Matrix3<f64>,
    pub trans: Vector3<f64>,
}

impl Default for SE3 {
    fn default() -> Self {
        Self::identity()
    }
}

impl SE3 {
    #[inline]
    pub fn identity() -> Self {
        SE3 { rot: Matrix3::identity(), trans: Vector3::zeros() }
    }
    #[inline]
    pub fn new(rot: Matrix3<f64>, trans: Vector3<f64>) -> Self {
        SE3 { rot, trans }
    }
    /// URDF `<origin xyz rpy>`: `R = Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        SE3 { rot: rpy_to_matrix(rpy), trans: Vector3::new(xyz[0], xyz[1], xyz[2]) }
    }
    /// `self * other` (`aMb * bMc = aMc`).
    #[inline]
    pub fn compose(&self, other: &SE3) -> SE3 {
        SE3 { rot: self.rot * other.rot, trans: self.rot * other.trans + self.trans }
    }
    #[inline]
    pub fn inverse(&self) -> SE3 {
        let rt = self.rot.transpose();
        SE3 { rot: rt, trans: -(rt * self.trans) }
    }
    #[inline]
    pub fn act_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rot * p + self.trans
    }
    /// Twist expressed in b → expressed in a.
    #[inline]
    pub fn act_motion(&self, m: &Motion) -> Motion {
        let w = self.rot * m.ang;
        Motion { lin: self.rot * m.lin + self.trans.cross(&w), ang: w }
    }
    /// Twist expressed in a → expressed in b.
    #[inline]
    pub fn act_inv_motion(&self, m: &Motion) -> Motion {
        let rt = self.rot.transpose();
        Motion { lin: rt * (m.lin - self.trans.cross(&m.ang)), ang: rt * m.ang }
    }
    /// Wrench expressed in b → expressed in a.
    #[inline]
    pub fn act_force(&self, f: &Force) -> Force {
        let lin = self.rot * f.lin;
        Force { lin, ang: self.rot * f.ang + self.trans.cross(&lin) }
    }
    /// Wrench expressed in a → expressed in b.
    #[inline]
    pub fn act_inv_force(&self, f: &Force) -> Force {
        let rt = self.rot.transpose();
        Force { lin: rt * f.lin, ang: rt * (f.ang - self.trans.cross(&f.lin)) }
    }
    /// Inertia expressed in b → expressed in a (about a's origin, in a's axes).
    #[inline]
    pub fn act_inertia(&self, y: &Inertia) -> Inertia {
        let h = self.rot * y.h;
        let p = &self.trans;
        // Parallel-axis theorem written with the first moment, so a zero mass stays exact:
        // i_o − ([h]×[p]× + [p]×[h]× + m [p]×²), with [a]×[b]× = b aᵀ − (a·b) 1 and
        // u = h + m p / 2, is i_o − (p uᵀ + u pᵀ) + 2 (u·p) 1: outer products, not 3×3 products.
        // Both terms are symmetric: the upper triangle is computed, the lower one copied.
        let u = h + p * (0.5 * y.mass);
        let d = 2.0 * u.dot(p);
        let (r, t) = (&self.rot, self.rot * y.i_o);
        let mut i_o = Matrix3::zeros();
        for a in 0..3 {
            for b in a..3 {
                let rir = t[(a, 0)] * r[(b, 0)] + t[(a, 1)] * r[(b, 1)] + t[(a, 2)] * r[(b, 2)];
                let v = rir - (p[a] * u[b] + u[a] * p[b]) + if a == b { d } else { 0.0 };
                i_o[(a, b)] = v;
                i_o[(b, a)] = v;
            }
        }
        Inertia { mass: y.mass, h: h + p * y.mass, i_o }
    }
}

/// URDF roll-pitch-yaw (fixed axes x, then y, then z).
pub fn rpy_to_matrix(rpy: [f64; 3]) -> Matrix3<f64> {
    let (sr, cr) = rpy[0].sin_cos();
    let (sp, cp) = rpy[1].sin_cos();
    let (sy, cy) = rpy[2].sin_cos();
    Matrix3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

/// Rotation by `angle` about the unit `axis` (Rodrigues).
#[inline]
pub fn axis_angle(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let k = skew(axis);
    Matrix3::identity() + k * s + k * k * (1.0 - c)
}

/// Spatial motion (twist / spatial acceleration), linear part first.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Motion {
    pub lin: Vector3<f64>,
    pub ang: Vector3<f64>,
}

impl Motion {
    #[inline]
    pub fn zero() -> Self {
        Motion { lin: Vector3::zeros(), ang: Vector3::zeros() }
    }
    #[inline]
    pub fn new(lin: Vector3<f64>, ang: Vector3<f64>) -> Self {
        Motion { lin, ang }
    }
    #[inline]
    pub fn scale(&self, s: f64) -> Motion {
        Motion { lin: self.lin * s, ang: self.ang * s }
    }
    #[inline]
    pub fn add(&self, o: &Motion) -> Motion {
        Motion { lin: self.lin + o.lin, ang: self.ang + o.ang }
    }
    /// Motion cross product `self × m`.
    #[inline]
    pub fn cross_motion(&self, m: &Motion) -> Motion {
        Motion { lin: self.ang.cross(&m.lin) + self.lin.cross(&m.ang), ang: self.ang.cross(&m.ang) }
    }
    /// Force cross product `self ×* f`.
    #[inline]
    pub fn cross_force(&self, f: &Force) -> Force {
        Force { lin: self.ang.cross(&f.lin), ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin) }
    }
    /// Power pairing `self · f`.
    #[inline]
    pub fn dot(&self, f: &Force) -> f64 {
        self.lin.dot(&f.lin) + self.ang.dot(&f.ang)
    }
    #[inline]
    pub fn to_vector6(&self) -> Vector6<f64> {
        Vector6::new(self.lin.x, self.lin.y, self.lin.z, self.ang.x, self.ang.y, self.ang.z)
    }
}

/// Spatial force (wrench), force first then moment.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Force {
    pub lin: Vector3<f64>,
    pub ang: Vector3<f64>,
}

impl Force {
    #[inline]
    pub fn zero() -> Self {
        Force { lin: Vector3::zeros(), ang: Vector3::zeros() }
    }
    #[inline]
    pub fn add(&self, o: &Force) -> Force {
        Force { lin: self.lin + o.lin, ang: self.ang + o.ang }
    }
    #[inline]
    pub fn to_vector6(&self) -> Vector6<f64> {
        Vector6::new(self.lin.x, self.lin.y, self.lin.z, self.ang.x, self.ang.y, self.ang.z)
    }
}

/// Rigid-body spatial inertia in some frame: mass, first moment `h = m·c` and rotational
/// inertia `i_o` about the frame origin (not about the centre of mass).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia {
    pub mass: f64,
    pub h: Vector3<f64>,
    pub i_o: Matrix3<f64>,
}

impl Default for Inertia {
    fn default() -> Self {
        Self::zero()
    }
}

impl Inertia {
    #[inline]
    pub fn zero() -> Self {
        Inertia { mass: 0.0, h: Vector3::zeros(), i_o: Matrix3::zeros() }
    }
    /// From mass, centre of mass and the rotational inertia about the centre of mass, all
    /// in this frame's axes.
    pub fn from_mass_com_inertia(mass: f64, com: Vector3<f64>, i_com: Matrix3<f64>) -> Self {
        let sc = skew(&com);
        Inertia { mass, h: com * mass, i_o: i_com - sc * sc * mass }
    }
    /// Centre of mass (the origin for a massless body).
    pub fn com(&self) -> Vector3<f64> {
        if self.mass > 0.0 {
            self.h / self.mass
        } else {
            Vector3::zeros()
        }
    }
    /// Rotational inertia about the centre of mass.
    pub fn inertia_about_com(&self) -> Matrix3<f64> {
        let c = self.com();
        let sc = skew(&c);
        self.i_o + sc * sc * self.mass
    }
    #[inline]
    pub fn add(&self, o: &Inertia) -> Inertia {
        Inertia { mass: self.mass + o.mass, h: self.h + o.h, i_o: self.i_o + o.i_o }
    }
    /// Uniform scaling (mass and inertia scale together: same shape, denser material).
    #[inline]
    pub fn scaled(&self, s: f64) -> Inertia {
        Inertia { mass: self.mass * s, h: self.h * s, i_o: self.i_o * s }
    }
    /// `I · m` → momentum (a force-like quantity).
    #[inline]
    pub fn mul_motion(&self, m: &Motion) -> Force {
        Force { lin: m.lin * self.mass - self.h.cross(&m.ang), ang: self.i_o * m.ang + self.h.cross(&m.lin) }
    }
    /// 6×6 matrix acting on `[v; w]`.
    pub fn to_matrix6(&self) -> Matrix6<f64> {
        let sh = skew(&self.h);
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Matrix3::identity() * self.mass));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-sh));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&sh);
        out.fixed_view_mut::<3, 3>(3, 3).copy_from(&self.i_o);
        out
    }
}

/// 6×6 matrix of `v ×` (motion cross product) on `[v; w]`.
pub fn motion_cross_matrix(m: &Motion) -> Matrix6<f64> {
    let sw = skew(&m.ang);
    let sv = skew(&m.lin);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&sw);
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&sv);
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&sw);
    out
}

/// 6×6 matrix of `v ×*` (force cross product) on `[f; n]`; equals `-(v×)ᵀ`.
pub fn force_cross_matrix(m: &Motion) -> Matrix6<f64> {
    let sw = skew(&m.ang);
    let sv = skew(&m.lin);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&sw);
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&sv);
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&sw);
    out
}

/// 6×6 matrix of `m ↦ m ×* h` for a fixed force `h` (Featherstone's `h ×̄*`). It is
/// skew-symmetric, which is what makes the Coriolis factorisation below satisfy
/// `Ṁ − 2C` skew-symmetric.
pub fn force_cross_bar_matrix(h: &Force) -> Matrix6<f64> {
    let sf = skew(&h.lin);
    let sn = skew(&h.ang);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-sf));
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-sf));
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&(-sn));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inertia_transform_matches_matrix_form() {
        let y = Inertia::from_mass_com_inertia(
            2.0,
            Vector3::new(0.1, -0.2, 0.3),
            Matrix3::new(0.3, 0.01, 0.02, 0.01, 0.4, 0.03, 0.02, 0.03, 0.5),
        );
        let x = SE3::new(axis_angle(&Vector3::new(0.0, 0.6, 0.8), 0.7), Vector3::new(0.5, 0.1, -0.4));
        let ya = x.act_inertia(&y);
        // Check against X* I X^-1 applied to a twist.
        let m = Motion::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(-0.5, 0.2, 0.9));
        let direct = ya.mul_motion(&m);
        let via = x.act_force(&y.mul_motion(&x.act_inv_motion(&m)));
        assert!((direct.lin - via.lin).norm() < 1e-12);
        assert!((direct.ang - via.ang).norm() < 1e-12);
        assert!((ya.to_matrix6() * m.to_vector6() - direct.to_vector6()).norm() < 1e-12);
    }

    #[test]
    fn cross_matrices_match_operators() {
        let v = Motion::new(Vector3::new(0.3, -1.0, 2.0), Vector3::new(-0.5, 0.2, 0.9));
        let m = Motion::new(Vector3::new(1.3, 0.4, -0.2), Vector3::new(0.1, -0.7, 0.3));
        let f = Force { lin: Vector3::new(2.0, -1.0, 0.5), ang: Vector3::new(0.2, 0.3, -0.4) };
        assert!((motion_cross_matrix(&v) * m.to_vector6() - v.cross_motion(&m).to_vector6()).norm() < 1e-14);
        assert!((force_cross_matrix(&v) * f.to_vector6() - v.cross_force(&f).to_vector6()).norm() < 1e-14);
        assert!((force_cross_bar_matrix(&f) * m.to_vector6() - m.cross_force(&f).to_vector6()).norm() < 1e-14);
    }
}
