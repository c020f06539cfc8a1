//! Camera conventions against an independent reference: the Python `mujoco` renderer's segmentation
//! centroids of spheres at known points (fixture from tools/sim/camera_fixture.py). The crate's
//! `T_wc = T_mujoco · diag(1, −1, −1, 1)` and its intrinsics must project the points onto them.

use bridgevla_sim::geom::{from_mujoco, mujoco_to_opencv};
use bridgevla_sim::render::intrinsics;
use mujoco_rs::prelude::*;
use nalgebra::{Matrix3, Point3, Rotation3, UnitQuaternion};

#[test]
fn projection_matches_mujocos_renderer() {
    let text = include_str!("fixtures/camera_projection.json");
    let fx: serde_json::Value = serde_json::from_str(text).unwrap();
    let model = MjModel::from_xml_string(fx["xml"].as_str().unwrap()).unwrap();
    let mut data = MjData::new(&model);
    data.forward();
    let (w, h) = (
        fx["width"].as_u64().unwrap() as u32,
        fx["height"].as_u64().unwrap() as u32,
    );
    let m = data.cam_xmat()[0];
    let rot =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&m)));
    let q = rot.quaternion();
    let t_mj = from_mujoco(&data.cam_xpos()[0], &[q.w, q.i, q.j, q.k]);
    let t_wc = mujoco_to_opencv(&t_mj);
    let k = intrinsics(fx["fovy"].as_f64().unwrap(), w, h);
    let mut worst: f64 = 0.0;
    for p in fx["points"].as_array().unwrap() {
        let pos: Vec<f64> = p["pos"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let c: Vec<f64> = p["centroid"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let pc = t_wc.inverse() * Point3::new(pos[0], pos[1], pos[2]);
        assert!(pc.z > 0.0, "point behind the camera in OpenCV axes");
        let (u, v) = (k[0] * pc.x / pc.z + k[2], k[1] * pc.y / pc.z + k[3]);
        worst = worst.max((u - c[0]).hypot(v - c[1]));
    }
    assert!(worst < 0.35, "projection off MuJoCo's render by {worst:.3} px");
    // The same without the flip is far off: the test distinguishes the conventions.
    let wrong = t_mj.inverse() * Point3::new(0.7, 0.0, 0.75);
    assert!(wrong.z < 0.0, "MuJoCo cameras look down their −z");
}
