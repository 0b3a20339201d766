//! Spatial (6D) motion and force vectors, ordered (linear, angular) as in Pinocchio, and their
//! transforms by rigid placements. `M = (R, p)` maps coordinates of a child frame to its parent.

use nalgebra::{Isometry3, Vector3};

use crate::model::Inertia;

/// A twist or spatial acceleration: `linear` is the velocity of the frame's origin point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    /// Linear part: the velocity (or acceleration) of the frame's origin, m/s (m/s^2).
    pub linear: Vector3<f64>,
    /// Angular part: angular velocity (or acceleration), rad/s (rad/s^2).
    pub angular: Vector3<f64>,
}

/// A wrench: `angular` is the moment about the frame's origin.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Force {
    /// Force, N.
    pub linear: Vector3<f64>,
    /// Moment about the frame's origin, N m.
    pub angular: Vector3<f64>,
}

impl Motion {
    /// No motion: both parts zero.
    pub const ZERO: Motion = Motion { linear: Vector3::new(0.0, 0.0, 0.0), angular: Vector3::new(0.0, 0.0, 0.0) };

    /// Rotation about `axis` at rate `rate` (a revolute joint's motion subspace times q̇).
    pub fn rotation(axis: &Vector3<f64>, rate: f64) -> Motion {
        Motion { linear: Vector3::zeros(), angular: axis * rate }
    }

    /// The motion cross product `self ×m other`.
    pub fn cross_motion(&self, other: &Motion) -> Motion {
        Motion {
            linear: self.angular.cross(&other.linear) + self.linear.cross(&other.angular),
            angular: self.angular.cross(&other.angular),
        }
    }

    /// The force cross product `self ×* force` (the dual of `cross_motion`).
    pub fn cross_force(&self, force: &Force) -> Force {
        Force {
            linear: self.angular.cross(&force.linear),
            angular: self.angular.cross(&force.angular) + self.linear.cross(&force.linear),
        }
    }
}

impl std::ops::Add for Motion {
    type Output = Motion;
    fn add(self, o: Motion) -> Motion {
        Motion { linear: self.linear + o.linear, angular: self.angular + o.angular }
    }
}

impl std::ops::Add for Force {
    type Output = Force;
    fn add(self, o: Force) -> Force {
        Force { linear: self.linear + o.linear, angular: self.angular + o.angular }
    }
}

impl std::ops::AddAssign for Force {
    fn add_assign(&mut self, o: Force) {
        self.linear += o.linear;
        self.angular += o.angular;
    }
}

/// Child-frame motion expressed in the parent frame.
pub fn motion_to_parent(m: &Isometry3<f64>, v: &Motion) -> Motion {
    let angular = m.rotation * v.angular;
    Motion { linear: m.rotation * v.linear + m.translation.vector.cross(&angular), angular }
}

/// Parent-frame motion expressed in the child frame.
pub fn motion_to_child(m: &Isometry3<f64>, v: &Motion) -> Motion {
    let inv = m.rotation.inverse();
    Motion { linear: inv * (v.linear - m.translation.vector.cross(&v.angular)), angular: inv * v.angular }
}

/// Child-frame wrench expressed in the parent frame.
pub fn force_to_parent(m: &Isometry3<f64>, f: &Force) -> Force {
    let linear = m.rotation * f.linear;
    Force { linear, angular: m.rotation * f.angular + m.translation.vector.cross(&linear) }
}

/// The momentum (as a wrench-like spatial vector) of a body with `inertia` moving at `v`.
pub fn momentum(inertia: &Inertia, v: &Motion) -> Force {
    // Velocity of the centre of mass is v + w × c; the linear momentum is m times it.
    let linear = inertia.mass_kg * (v.linear - inertia.com_m.cross(&v.angular));
    Force { linear, angular: inertia.rotational_kgm2 * v.angular + inertia.com_m.cross(&linear) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn placement() -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(0.3, -0.2, 0.5), UnitQuaternion::from_euler_angles(0.3, -0.7, 1.1))
    }

    #[test]
    fn transforms_round_trip_and_preserve_power() {
        let m = placement();
        let v = Motion { linear: Vector3::new(1.0, 2.0, -0.5), angular: Vector3::new(-0.3, 0.8, 0.2) };
        let f = Force { linear: Vector3::new(3.0, -1.0, 2.0), angular: Vector3::new(0.5, 0.1, -0.7) };
        let back = motion_to_child(&m, &motion_to_parent(&m, &v));
        assert!((back.linear - v.linear).norm() < 1e-12 && (back.angular - v.angular).norm() < 1e-12);
        // Power f·v does not depend on the frame it is computed in.
        let power = |v: &Motion, f: &Force| v.linear.dot(&f.linear) + v.angular.dot(&f.angular);
        let (vp, fp) = (motion_to_parent(&m, &v), force_to_parent(&m, &f));
        assert!((power(&v, &f) - power(&vp, &fp)).abs() < 1e-12);
    }

    #[test]
    fn point_mass_momentum() {
        let inertia =
            Inertia { mass_kg: 2.0, com_m: Vector3::new(0.0, 1.0, 0.0), rotational_kgm2: nalgebra::Matrix3::zeros() };
        // Spinning about z at 3 rad/s moves the point at (0,1,0) with velocity (-3,0,0).
        let h = momentum(&inertia, &Motion::rotation(&Vector3::z(), 3.0));
        assert!((h.linear - Vector3::new(-6.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((h.angular - Vector3::new(0.0, 0.0, 6.0)).norm() < 1e-12);
    }
}
