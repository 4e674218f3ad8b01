//! Poses as matrices: the one conversion that the camera, Eq. 1 and the RELLIS-3D files share.

use parry3d::math::{Mat3, Pose, Rot3, Vector};

/// `a_from_b` as a row-major homogeneous 4x4 matrix: `p_in_a = M * [p_in_b, 1]`.
pub fn rows_4x4(a_from_b: &Pose) -> [[f32; 4]; 4] {
    let r = Mat3::from_quat(a_from_b.rotation);
    let t = a_from_b.translation;
    [
        [r.x_axis.x, r.y_axis.x, r.z_axis.x, t.x],
        [r.x_axis.y, r.y_axis.y, r.z_axis.y, t.y],
        [r.x_axis.z, r.y_axis.z, r.z_axis.z, t.z],
        [0.0, 0.0, 0.0, 1.0],
    ]
}

/// The top three rows of [`rows_4x4`], flattened row by row (KITTI's and RELLIS-3D's 12 numbers).
pub fn rows_3x4(a_from_b: &Pose) -> [f32; 12] {
    let m = rows_4x4(a_from_b);
    std::array::from_fn(|i| m[i / 4][i % 4])
}

/// The pose of 12 row-major numbers of [`rows_3x4`]; the rotation is re-normalised.
pub fn from_rows_3x4(v: &[f32; 12]) -> Pose {
    let m = Mat3::from_cols(
        Vector::new(v[0], v[4], v[8]),
        Vector::new(v[1], v[5], v[9]),
        Vector::new(v[2], v[6], v[10]),
    );
    Pose::from_parts(Vector::new(v[3], v[7], v[11]), Rot3::from_mat3(&m).normalize())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_pose_maps_a_known_point_and_round_trips() {
        // 90 degrees about z, then 1 m along x: (1, 0, 0) -> (1, 1, 0).
        let pose = Pose::from_parts(
            Vector::new(1.0, 0.0, 0.0),
            Rot3::from_rotation_z(std::f32::consts::FRAC_PI_2),
        );
        let m = rows_4x4(&pose);
        let p = [1.0f32, 0.0, 0.0, 1.0];
        let q: Vec<f32> = (0..4).map(|i| (0..4).map(|j| m[i][j] * p[j]).sum()).collect();
        assert!(
            (q[0] - 1.0).abs() < 1e-6 && (q[1] - 1.0).abs() < 1e-6 && q[2].abs() < 1e-6 && q[3] == 1.0,
            "{q:?}"
        );
        let back = from_rows_3x4(&rows_3x4(&pose));
        assert!((back.translation - pose.translation).length() < 1e-6);
        assert!(back.rotation.dot(pose.rotation).abs() > 1.0 - 1e-6);
    }
}
