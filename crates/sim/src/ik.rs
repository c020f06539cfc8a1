//! Inverse kinematics of the two 7-DoF arms (`arm.rs`): damped least squares on MuJoCo's own site
//! Jacobians (`mj_jacSite`), with joint limits and a null-space pull towards the nominal posture.
//!
//! One iteration, for the end-effector site pose `(p, R)` at joint values `q` (7) and the target
//! `(p*, R*)`:
//!
//! ```text
//! e   = [p* − p ; log(R* · Rᵀ)]                      (6: metres, then radians as a world-frame rotation vector)
//! J   = [jacp ; jacr] restricted to the arm's 7 dofs (6×7, from mj_kinematics + mj_comPos + mj_jacSite)
//! dq  = Jᵀ (J Jᵀ + λ² I)⁻¹ e  +  (I − J⁺J) · k (q_nominal − q)
//! q  ← clamp(q + dq, limits)
//! ```
//!
//! The null-space projector uses the exact pseudo-inverse (SVD), so the posture term never pulls the end
//! effector off its target; the damping λ keeps steps bounded near singularities and for unreachable
//! targets, where the arm stretches towards the target and stops at its limits (never NaN). A joint
//! pinned at a limit by the step drops out of that iteration's Jacobian, so the others take over.
//!
//! The solver works on a private scratch `MjData` of the scene's model, so solving never disturbs the
//! simulation state.
//!
//! ```no_run
//! use bridgevla_sim::{ik::Ik, physics::Sim, scene::{Layout, Embodiment}, arm::NOMINAL};
//! let sim = Sim::new(&Layout::empty(Embodiment::Robot)).unwrap();
//! let mut ik = Ik::new(sim.model_rc()).unwrap();
//! let target = ik.fk(0, &NOMINAL[0]);
//! let sol = ik.solve(0, &NOMINAL[0], &target);
//! assert!(sol.converged && sol.pos_err < 1e-4);
//! ```

use std::rc::Rc;

use mujoco_rs::prelude::*;
use nalgebra::{
    Isometry3, Matrix3, Rotation3, SMatrix, SVector, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::arm::{JOINTS, LIMITS, NOMINAL, joint_name, side_tag, site_name};
use crate::error::{Result, SimError};

type Jac = SMatrix<f64, 6, JOINTS>;
type Q = SVector<f64, JOINTS>;

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkConfig {
    /// λ of the damped least squares (in the mixed metre/radian units of `e`).
    pub damping: f64,
    pub max_iterations: usize,
    /// Converged when the position error is below this (metres) …
    pub tol_pos: f64,
    /// … and the rotation error below this (radians).
    pub tol_rot: f64,
    /// Null-space pull towards the nominal posture per iteration (fraction of the gap).
    pub posture_gain: f64,
    /// Largest joint change of one iteration (radians); larger steps are scaled down as a whole.
    pub max_step: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            damping: 0.03,
            max_iterations: 60,
            tol_pos: 1e-5,
            tol_rot: 1e-4,
            posture_gain: 0.05,
            max_step: 0.3,
        }
    }
}

/// The result of one solve: joint values (always finite and within limits) and the residual.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    pub q: [f64; JOINTS],
    pub pos_err: f64,
    pub rot_err: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Model addresses of one arm.
#[derive(Debug, Clone)]
pub struct ArmIndex {
    pub qpos: [usize; JOINTS],
    pub dof: [usize; JOINTS],
    pub limits: [(f64, f64); JOINTS],
    pub site: usize,
}

impl ArmIndex {
    /// Finds arm `side`'s joints and end-effector site in `model`.
    pub fn resolve(model: &MjModel, side: usize) -> Result<Self> {
        let tag = side_tag(side);
        let mut qpos = [0; JOINTS];
        let mut dof = [0; JOINTS];
        let mut limits = LIMITS;
        for j in 0..JOINTS {
            let name = joint_name(tag, j);
            let id = model
                .name_to_id(MjtObjBase::mjOBJ_JOINT, &name)
                .ok_or(SimError::MissingName { kind: "joint", name })?;
            qpos[j] = model.jnt_qposadr()[id] as usize;
            dof[j] = model.jnt_dofadr()[id] as usize;
            let r = model.jnt_range()[id];
            limits[j] = (r[0], r[1]);
        }
        let name = site_name(tag);
        let site = model
            .name_to_id(MjtObjBase::mjOBJ_SITE, &name)
            .ok_or(SimError::MissingName { kind: "site", name })?;
        Ok(Self {
            qpos,
            dof,
            limits,
            site,
        })
    }

    pub fn clamp(&self, q: &mut [f64; JOINTS]) {
        for (v, (lo, hi)) in q.iter_mut().zip(self.limits) {
            *v = v.clamp(lo, hi);
        }
    }
}

/// A site's world pose from MuJoCo's `site_xpos` / `site_xmat` (row-major).
pub fn site_pose(data: &MjData<Rc<MjModel>>, site: usize) -> Isometry3<f64> {
    let p = data.site_xpos()[site];
    let m = data.site_xmat()[site];
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_row_slice(&m));
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The IK solver for both arms of one compiled scene.
pub struct Ik {
    data: MjData<Rc<MjModel>>,
    arms: [ArmIndex; 2],
    pub config: IkConfig,
}

impl std::fmt::Debug for Ik {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ik").field("config", &self.config).finish()
    }
}

impl Ik {
    pub fn new(model: Rc<MjModel>) -> Result<Self> {
        let arms = [ArmIndex::resolve(&model, 0)?, ArmIndex::resolve(&model, 1)?];
        let mut data = MjData::new(model);
        // Both arms start at their nominal postures (each solve sets its own arm's joints anyway).
        for (arm, nominal) in arms.iter().zip(&NOMINAL) {
            for (&a, &v) in arm.qpos.iter().zip(nominal) {
                data.qpos_mut()[a] = v;
            }
        }
        Ok(Self {
            data,
            arms,
            config: IkConfig::default(),
        })
    }

    pub fn arm(&self, side: usize) -> &ArmIndex {
        &self.arms[side]
    }

    fn set_q(&mut self, side: usize, q: &[f64; JOINTS]) {
        for (&a, &v) in self.arms[side].qpos.iter().zip(q) {
            self.data.qpos_mut()[a] = v;
        }
    }

    /// MuJoCo's forward kinematics: the end-effector site pose of arm `side` at joint values `q`.
    pub fn fk(&mut self, side: usize, q: &[f64; JOINTS]) -> Isometry3<f64> {
        self.set_q(side, q);
        self.data.kinematics();
        site_pose(&self.data, self.arms[side].site)
    }

    /// Site pose and 6×7 Jacobian at `q`.
    fn linearize(&mut self, side: usize, q: &[f64; JOINTS]) -> (Isometry3<f64>, Jac) {
        self.set_q(side, q);
        self.data.kinematics();
        // mj_jacSite reads the dof axes and anchors that mj_comPos computes.
        self.data.com_pos();
        let arm = &self.arms[side];
        let pose = site_pose(&self.data, arm.site);
        let (jp, jr) = self.data.jac_site(true, true, arm.site);
        let nv = jp.len() / 3;
        let mut jac = Jac::zeros();
        for (c, &d) in arm.dof.iter().enumerate() {
            for r in 0..3 {
                jac[(r, c)] = jp[r * nv + d];
                jac[(r + 3, c)] = jr[r * nv + d];
            }
        }
        (pose, jac)
    }

    /// Solves for joint values that put arm `side`'s end-effector site at `target`, starting from `q0`.
    /// Unreachable targets give the best effort found (finite, within limits, `converged: false`).
    pub fn solve(&mut self, side: usize, q0: &[f64; JOINTS], target: &Isometry3<f64>) -> IkSolution {
        let cfg = self.config;
        let mut q = *q0;
        self.arms[side].clamp(&mut q);
        let finite = target.translation.vector.iter().all(|v| v.is_finite())
            && target.rotation.coords.iter().all(|v| v.is_finite());
        if !finite || !q.iter().all(|v| v.is_finite()) {
            // Nothing sensible to aim at (a policy emitted NaN): hold still and say so.
            let q = if q.iter().all(|v| v.is_finite()) {
                q
            } else {
                NOMINAL[side]
            };
            return IkSolution {
                q,
                pos_err: f64::INFINITY,
                rot_err: f64::INFINITY,
                iterations: 0,
                converged: false,
            };
        }
        let mut best = (f64::INFINITY, q, f64::INFINITY, f64::INFINITY);
        let mut iterations = 0;
        loop {
            let (pose, jac) = self.linearize(side, &q);
            let ep = target.translation.vector - pose.translation.vector;
            let er = (target.rotation * pose.rotation.inverse()).scaled_axis();
            let (pos_err, rot_err) = (ep.norm(), er.norm());
            // Rank by the same mixed norm the least squares minimizes.
            let score = pos_err * pos_err + rot_err * rot_err;
            if score < best.0 {
                best = (score, q, pos_err, rot_err);
            }
            let converged = pos_err < cfg.tol_pos && rot_err < cfg.tol_rot;
            if converged || iterations >= cfg.max_iterations {
                let (_, q, pos_err, rot_err) = best;
                return IkSolution {
                    q,
                    pos_err,
                    rot_err,
                    iterations,
                    converged: pos_err < cfg.tol_pos && rot_err < cfg.tol_rot,
                };
            }
            iterations += 1;
            let e = Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z);
            let dq = self.step(side, &q, jac, &e);
            let mut next = q;
            for j in 0..JOINTS {
                next[j] += dq[j];
            }
            self.arms[side].clamp(&mut next);
            if next == q {
                // Pinned at the limits with nowhere to go: the best effort is final.
                iterations = cfg.max_iterations;
            }
            q = next;
        }
    }

    /// One damped least-squares step with the null-space posture term; joints that the step would push
    /// past a limit they sit at are frozen and the step recomputed without them.
    fn step(&self, side: usize, q: &[f64; JOINTS], mut jac: Jac, e: &Vector6<f64>) -> Q {
        let cfg = self.config;
        let limits = &self.arms[side].limits;
        let mut frozen = [false; JOINTS];
        let mut dq = Q::zeros();
        for _pass in 0..2 {
            for (c, &f) in frozen.iter().enumerate() {
                if f {
                    jac.set_column(c, &Vector6::zeros());
                }
            }
            let a = jac * jac.transpose() + SMatrix::<f64, 6, 6>::identity() * cfg.damping.powi(2);
            let task = match a.cholesky() {
                Some(ch) => jac.transpose() * ch.solve(e),
                None => Q::zeros(),
            };
            // Exact null-space projector I − J⁺J from the SVD (rank by a small singular-value cut).
            let svd = jac.svd(false, true);
            let mut proj = SMatrix::<f64, JOINTS, JOINTS>::identity();
            if let Some(vt) = svd.v_t {
                for (i, &s) in svd.singular_values.iter().enumerate() {
                    if s > 1e-6 {
                        let v = vt.row(i).transpose();
                        proj -= v * v.transpose();
                    }
                }
            }
            let mut posture = Q::zeros();
            for j in 0..JOINTS {
                if !frozen[j] {
                    posture[j] = cfg.posture_gain * (NOMINAL[side][j] - q[j]);
                }
            }
            dq = task + proj * posture;
            for j in 0..JOINTS {
                if frozen[j] {
                    dq[j] = 0.0;
                }
            }
            let largest = dq.amax();
            if largest > cfg.max_step {
                dq *= cfg.max_step / largest;
            }
            if !dq.iter().all(|v| v.is_finite()) {
                return Q::zeros();
            }
            let mut again = false;
            for j in 0..JOINTS {
                let (lo, hi) = limits[j];
                if !frozen[j] && ((q[j] <= lo + 1e-9 && dq[j] < 0.0) || (q[j] >= hi - 1e-9 && dq[j] > 0.0)) {
                    frozen[j] = true;
                    again = true;
                }
            }
            if !again {
                break;
            }
        }
        dq
    }
}

/// The distance (metres) and rotation angle (radians) between two poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d: Vector3<f64> = a.translation.vector - b.translation.vector;
    (d.norm(), a.rotation.angle_to(&b.rotation))
}
