//! The optional proprioceptive state input (an ablation: the paper's model has none). Both end-effector
//! poses in the robot's base frame and both gripper states, as [`STATE_DIM`] numbers: per arm (left, then
//! right) `x y z` in metres and the first two columns of the rotation matrix (the continuous 6-D rotation
//! representation of Zhou et al., 2019, which has no wrap-around), then the grippers mapped from {0, 1} to
//! {−1, 1} as their action targets are (SPEC §3). Positions are used as they are: a robot's workspace is
//! within a metre of its base, the scale the model's inputs have.

use crate::pose::Pose;

/// Length of the state vector: 2 × (3 + 6) + 2.
pub const STATE_DIM: usize = 20;

/// The state of a robot with end-effectors `left`, `right` (base frame) and grippers `gripper` (1 = closed).
pub fn robot_state(left: &Pose, right: &Pose, gripper: [f64; 2]) -> [f32; STATE_DIM] {
    let mut s = [0f32; STATE_DIM];
    for (arm, pose) in [left, right].into_iter().enumerate() {
        let o = arm * 9;
        let t = pose.translation();
        let r = pose.rotation().to_rotation_matrix();
        let m = r.matrix();
        for i in 0..3 {
            s[o + i] = t[i] as f32;
            s[o + 3 + i] = m[(i, 0)] as f32;
            s[o + 6 + i] = m[(i, 1)] as f32;
        }
    }
    s[18] = (2.0 * gripper[0] - 1.0) as f32;
    s[19] = (2.0 * gripper[1] - 1.0) as f32;
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_state_holds_positions_rotation_columns_and_grippers() {
        let left = Pose::from_xyz_euler([0.1, -0.2, 0.3], [0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let right = Pose::from_xyz_euler([0.4, 0.5, 0.6], [0.0; 3]);
        let s = robot_state(&left, &right, [1.0, 0.0]);
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(close(&s[0..3], &[0.1, -0.2, 0.3]));
        // A quarter turn about z: the x axis goes to y, the y axis to −x.
        assert!(
            close(&s[3..9], &[0.0, 1.0, 0.0, -1.0, 0.0, 0.0]),
            "{:?}",
            &s[3..9]
        );
        assert!(close(&s[9..18], &[0.4, 0.5, 0.6, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]));
        assert_eq!(&s[18..], &[1.0, -1.0]);
    }
}
