//! Frame conventions, in one place (`docs/design.md`, frames).
//!
//! The controller and the paper work in **ENU** (x east, y north, z up) with a **FLU** body
//! (x forward, y left, z up). MAVLink and PX4 use **NED** with an **FRD** body. The maps are
//!
//! * `T = [[0,1,0],[1,0,0],[0,0,-1]]`: NED ↔ ENU vectors (its own inverse);
//! * `S = diag(1,-1,-1)`: FRD ↔ FLU vectors and body rates (its own inverse);
//! * `R_enu_flu = T · R_ned_frd · S`.
//!
//! Nothing else in the crate converts frames.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// `T`: NED ↔ ENU for inertial vectors (positions, velocities, forces).
pub fn ned_to_enu(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, -v.z)
}

/// `T` again (it is its own inverse).
pub fn enu_to_ned(v: Vector3<f64>) -> Vector3<f64> {
    ned_to_enu(v)
}

/// `S`: FRD ↔ FLU for body vectors and body rates.
pub fn frd_to_flu(v: Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.y, -v.z)
}

/// `S` again.
pub fn flu_to_frd(v: Vector3<f64>) -> Vector3<f64> {
    frd_to_flu(v)
}

fn t_matrix() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

fn s_matrix() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// `R_enu_flu = T · R_ned_frd · S` for attitudes given as body→inertial quaternions.
pub fn attitude_ned_frd_to_enu_flu(q_ned_frd: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let r = t_matrix() * q_ned_frd.to_rotation_matrix().into_inner() * s_matrix();
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
}

/// The inverse map, `R_ned_frd = T · R_enu_flu · S`.
pub fn attitude_enu_flu_to_ned_frd(q_enu_flu: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    // T and S are their own inverses, so the same formula maps back.
    let r = t_matrix() * q_enu_flu.to_rotation_matrix().into_inner() * s_matrix();
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
}

/// MAVLink's quaternion order `[w, x, y, z]` to a unit quaternion (normalized; `None` if not finite
/// or zero).
pub fn quat_from_wxyz(q: [f32; 4]) -> Option<UnitQuaternion<f64>> {
    let q = nalgebra::Quaternion::new(q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64);
    let n = q.norm();
    if !n.is_finite() || n < 1e-6 {
        return None;
    }
    Some(UnitQuaternion::from_quaternion(q))
}

/// Unit quaternion to MAVLink's `[w, x, y, z]`.
pub fn quat_to_wxyz(q: &UnitQuaternion<f64>) -> [f32; 4] {
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_are_involutions() {
        let v = Vector3::new(1.0, -2.0, 3.5);
        assert_eq!(enu_to_ned(ned_to_enu(v)), v);
        assert_eq!(flu_to_frd(frd_to_flu(v)), v);
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let back = attitude_enu_flu_to_ned_frd(&attitude_ned_frd_to_enu_flu(&q));
        assert!(back.angle_to(&q) < 1e-12);
    }

    #[test]
    fn level_north_facing_vehicle() {
        // PX4: identity NED/FRD attitude = level, nose north. In ENU/FLU the nose (x_B) points
        // north = +y and the thrust axis (z_B) up.
        let q = attitude_ned_frd_to_enu_flu(&UnitQuaternion::identity());
        let r = q.to_rotation_matrix();
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-12);
        assert!((r * Vector3::z() - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn nose_down_pitch_accelerates_forward_in_both_frames() {
        // NED/FRD: pitch θ < 0 is nose down. Thrust acts along -z_FRD.
        let theta = -0.3_f64;
        let q_ned = UnitQuaternion::from_euler_angles(0.0, theta, 0.0);
        let thrust_ned = q_ned * Vector3::new(0.0, 0.0, -1.0);
        assert!(thrust_ned.x > 0.0, "NED: thrust tilts to the north");
        // ENU/FLU: thrust along +z_B.
        let q_enu = attitude_ned_frd_to_enu_flu(&q_ned);
        let thrust_enu = q_enu * Vector3::z();
        assert!(thrust_enu.y > 0.0, "ENU: thrust tilts to the north (+y)");
        assert!((ned_to_enu(thrust_ned) - thrust_enu).norm() < 1e-12);
    }

    #[test]
    fn positive_frd_roll_rate_rolls_right_wing_down() {
        // Body roll rate p_FRD > 0 (right wing down). Rotate a level ENU vehicle by the FLU rate.
        let p_frd = Vector3::new(0.5, 0.0, 0.0);
        let w_flu = frd_to_flu(p_frd);
        assert_eq!(
            w_flu,
            Vector3::new(0.5, 0.0, 0.0),
            "roll rate keeps its sign (x axis shared)"
        );
        let q0 = attitude_ned_frd_to_enu_flu(&UnitQuaternion::identity());
        let q1 = q0 * UnitQuaternion::from_scaled_axis(w_flu * 0.1);
        // Right wing = -y_FLU; it should go down (negative ENU z).
        let right_wing = q1 * Vector3::new(0.0, -1.0, 0.0);
        assert!(right_wing.z < 0.0);
    }
}
