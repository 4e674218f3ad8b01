//! The pinhole camera: intrinsics (K, 3x4), the LiDAR-to-camera extrinsics (T, 4x4) exactly as
//! Eq. 1 of the paper uses them (`I = K T P`), and projection.

use parry3d::math::{Mat3, Pose, Rot3, Vector};

use crate::scenario::spec::CameraSpec;

/// RELLIS-3D's camera intrinsics at its native 1920 x 1200.
pub const RELLIS_INTRINSICS: (f32, f32, f32, f32, u32, u32) = (2813.6, 2808.3, 969.3, 624.0, 1920, 1200);

/// A pinhole camera mounted on the LiDAR.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraModel {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f32,
    pub fy_px: f32,
    pub cx_px: f32,
    pub cy_px: f32,
    /// Pose of the camera's optical frame (z forward, x right, y down) in the LiDAR frame.
    pub lidar_from_optical: Pose,
}

/// Rotation from a body frame (x forward, y left, z up) to the optical frame (z forward,
/// x right, y down): optical x = -body y, optical y = -body z, optical z = body x.
pub fn body_from_optical_rotation() -> Rot3 {
    // Columns: the optical axes expressed in the body frame.
    Rot3::from_mat3(&Mat3::from_cols(Vector::NEG_Y, Vector::NEG_Z, Vector::X))
}

impl CameraModel {
    /// Resolves a scenario's camera: RELLIS-3D intrinsics scaled to the resolution unless
    /// given, extrinsics from the mount's position and roll/pitch/yaw (pitch positive looks
    /// down).
    pub fn from_spec(spec: &CameraSpec) -> CameraModel {
        let (fx, fy, cx, cy, w, h) = RELLIS_INTRINSICS;
        let (sx, sy) = (spec.width_px as f32 / w as f32, spec.height_px as f32 / h as f32);
        let [roll, pitch, yaw] = spec.lidar_from_camera_rpy_deg.map(f32::to_radians);
        let body = Rot3::from_rotation_z(yaw) * Rot3::from_rotation_y(pitch) * Rot3::from_rotation_x(roll);
        let [x, y, z] = spec.lidar_from_camera_xyz_m;
        CameraModel {
            width_px: spec.width_px,
            height_px: spec.height_px,
            fx_px: spec.fx_px.unwrap_or(fx * sx),
            fy_px: spec.fy_px.unwrap_or(fy * sy),
            cx_px: spec.cx_px.unwrap_or(cx * sx),
            cy_px: spec.cy_px.unwrap_or(cy * sy),
            lidar_from_optical: Pose::from_parts(Vector::new(x, y, z), body * body_from_optical_rotation()),
        }
    }

    /// K, the 3x4 intrinsic matrix of Eq. 1, row-major.
    pub fn k_3x4(&self) -> [[f32; 4]; 3] {
        [
            [self.fx_px, 0.0, self.cx_px, 0.0],
            [0.0, self.fy_px, self.cy_px, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]
    }

    /// T, the 4x4 extrinsic matrix of Eq. 1 (camera optical frame from LiDAR frame), row-major.
    pub fn t_4x4(&self) -> [[f32; 4]; 4] {
        crate::pose::rows_4x4(&self.lidar_from_optical.inverse())
    }

    /// Eq. 1: projects a LiDAR-frame point with `K T P`. Returns continuous pixel coordinates
    /// (u right, v down; pixel (i, j) covers [i, i+1) x [j, j+1)) and the depth along the
    /// optical axis, or `None` behind the camera or outside the image.
    pub fn project(&self, point_in_lidar: Vector) -> Option<(f32, f32, f32)> {
        let (k, t) = (self.k_3x4(), self.t_4x4());
        let p = [point_in_lidar.x, point_in_lidar.y, point_in_lidar.z, 1.0];
        let mut cam = [0.0f32; 4];
        for (i, row) in t.iter().enumerate() {
            cam[i] = row.iter().zip(p.iter()).map(|(a, b)| a * b).sum();
        }
        let mut img = [0.0f32; 3];
        for (i, row) in k.iter().enumerate() {
            img[i] = row.iter().zip(cam.iter()).map(|(a, b)| a * b).sum();
        }
        let depth = img[2];
        if depth <= 1e-3 {
            return None;
        }
        let (u, v) = (img[0] / depth, img[1] / depth);
        (u >= 0.0 && v >= 0.0 && u < self.width_px as f32 && v < self.height_px as f32).then_some((u, v, depth))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::spec::CameraSpec;

    #[test]
    fn rellis_intrinsics_scale_with_resolution() {
        let cam = CameraModel::from_spec(&CameraSpec::default());
        assert!((cam.fx_px - 2813.6 / 3.0).abs() < 1e-3);
        assert!((cam.cy_px - 208.0).abs() < 1e-3);
    }

    #[test]
    fn a_known_point_projects_where_expected() {
        // Camera at the LiDAR origin looking along LiDAR x, no tilt.
        let spec = CameraSpec {
            lidar_from_camera_xyz_m: [0.0; 3],
            lidar_from_camera_rpy_deg: [0.0; 3],
            ..CameraSpec::default()
        };
        let cam = CameraModel::from_spec(&spec);
        // Straight ahead: the principal point, at depth 10.
        let (u, v, d) = cam.project(Vector::new(10.0, 0.0, 0.0)).expect("in view");
        assert!((u - cam.cx_px).abs() < 1e-3 && (v - cam.cy_px).abs() < 1e-3 && (d - 10.0).abs() < 1e-4);
        // 1 m to the left (LiDAR +y) and 0.5 m up at 10 m: u = cx - fx/10, v = cy - fy/20.
        let (u, v, _) = cam.project(Vector::new(10.0, 1.0, 0.5)).expect("in view");
        assert!((u - (cam.cx_px - cam.fx_px * 0.1)).abs() < 1e-2, "{u}");
        assert!((v - (cam.cy_px - cam.fy_px * 0.05)).abs() < 1e-2, "{v}");
        // Behind the camera: nothing.
        assert!(cam.project(Vector::new(-5.0, 0.0, 0.0)).is_none());
        // With a pitch of +10 deg (looking down), a point on the axis drops to the image top.
        let spec = CameraSpec {
            lidar_from_camera_rpy_deg: [0.0, 10.0, 0.0],
            ..spec
        };
        let cam = CameraModel::from_spec(&spec);
        let (_, v, _) = cam.project(Vector::new(10.0, 0.0, 0.0)).expect("in view");
        assert!(
            (v - (cam.cy_px - cam.fy_px * 10f32.to_radians().tan())).abs() < 0.05,
            "{v}"
        );
    }
}
