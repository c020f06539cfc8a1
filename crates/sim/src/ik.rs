//! Inverse kinematics of any joint chain ending in a site ([`Chain`]): damped least squares on MuJoCo's
//! own site Jacobians (`mj_jacSite`), with joint limits and a null-space pull towards a nominal posture.
//! [`Ik`] applies it to the two 7-DoF arms (`arm.rs`); the ALOHA scenes (`aloha/`) to the ViperX 300s'
//! 6-DoF arms through [`ChainIk`].
//!
//! One iteration, for the end-effector site pose `(p, R)` at joint values `q` (n) and the target
//! `(p*, R*)`:
//!
//! ```text
//! e   = [p* − p ; log(R* · Rᵀ)]                      (6: metres, then radians as a world-frame rotation vector)
//! J   = [jacp ; jacr] restricted to the chain's n dofs (6×n, from mj_kinematics + mj_comPos + mj_jacSite)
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
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6,
};

use crate::arm::{JOINTS, LIMITS, NOMINAL, joint_name, side_tag, site_name};
use crate::error::{Result, SimError};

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

    /// This arm as a [`Chain`] with its nominal posture.
    pub fn chain(&self, side: usize) -> Chain {
        Chain {
            qpos: self.qpos.to_vec(),
            dof: self.dof.to_vec(),
            limits: self.limits.to_vec(),
            site: self.site,
            nominal: NOMINAL[side].to_vec(),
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

/// One kinematic chain of any length: the joints the solver may move (addresses and limits), the site it
/// tracks, and the posture its null-space term pulls towards. The robot's 7-DoF arms ([`ArmIndex`]) and
/// the ALOHA ViperX 300s arms (6 DoF, `aloha/`) are both chains.
#[derive(Debug, Clone, PartialEq)]
pub struct Chain {
    pub qpos: Vec<usize>,
    pub dof: Vec<usize>,
    pub limits: Vec<(f64, f64)>,
    pub site: usize,
    pub nominal: Vec<f64>,
}

impl Chain {
    /// Resolves hinge/slide joints `joints` (in chain order) and site `site` in `model`, with the joint
    /// ranges of the model as limits.
    pub fn resolve<S: AsRef<str>>(
        model: &MjModel,
        joints: &[S],
        site: &str,
        nominal: &[f64],
    ) -> Result<Self> {
        if nominal.len() != joints.len() {
            return Err(SimError::Invalid {
                op: "ik_chain",
                message: format!(
                    "{} joints but a nominal posture of {}",
                    joints.len(),
                    nominal.len()
                ),
            });
        }
        let mut chain = Chain {
            qpos: Vec::with_capacity(joints.len()),
            dof: Vec::with_capacity(joints.len()),
            limits: Vec::with_capacity(joints.len()),
            site: 0,
            nominal: nominal.to_vec(),
        };
        for name in joints {
            let name = name.as_ref();
            let id =
                model
                    .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
                    .ok_or_else(|| SimError::MissingName {
                        kind: "joint",
                        name: name.to_string(),
                    })?;
            chain.qpos.push(model.jnt_qposadr()[id] as usize);
            chain.dof.push(model.jnt_dofadr()[id] as usize);
            let r = model.jnt_range()[id];
            chain.limits.push((r[0], r[1]));
        }
        chain.site = model
            .name_to_id(MjtObjBase::mjOBJ_SITE, site)
            .ok_or_else(|| SimError::MissingName {
                kind: "site",
                name: site.to_string(),
            })?;
        Ok(chain)
    }

    pub fn len(&self) -> usize {
        self.qpos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.qpos.is_empty()
    }

    pub fn clamp(&self, q: &mut [f64]) {
        for (v, &(lo, hi)) in q.iter_mut().zip(&self.limits) {
            *v = v.clamp(lo, hi);
        }
    }

    fn write(&self, data: &mut MjData<Rc<MjModel>>, q: &[f64]) {
        for (&a, &v) in self.qpos.iter().zip(q) {
            data.qpos_mut()[a] = v;
        }
    }
}

/// The result of a solve on a [`Chain`]: joint values (finite, within limits) and the residual.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainSolution {
    pub q: Vec<f64>,
    pub pos_err: f64,
    pub rot_err: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// MuJoCo's forward kinematics of `chain` at `q` on scratch `data`: the tracked site's world pose.
pub fn chain_fk(data: &mut MjData<Rc<MjModel>>, chain: &Chain, q: &[f64]) -> Isometry3<f64> {
    chain.write(data, q);
    data.kinematics();
    site_pose(data, chain.site)
}

/// Site pose and 6×n Jacobian of `chain` at `q`.
fn linearize(data: &mut MjData<Rc<MjModel>>, chain: &Chain, q: &[f64]) -> (Isometry3<f64>, DMatrix<f64>) {
    chain.write(data, q);
    data.kinematics();
    // mj_jacSite reads the dof axes and anchors that mj_comPos computes.
    data.com_pos();
    let pose = site_pose(data, chain.site);
    let (jp, jr) = data.jac_site(true, true, chain.site);
    let nv = jp.len() / 3;
    let mut jac = DMatrix::zeros(6, chain.len());
    for (c, &d) in chain.dof.iter().enumerate() {
        for r in 0..3 {
            jac[(r, c)] = jp[r * nv + d];
            jac[(r + 3, c)] = jr[r * nv + d];
        }
    }
    (pose, jac)
}

/// Damped least squares for `chain` on scratch `data` (see the module docs): puts the chain's site at
/// `target`, starting from `q0`. Unreachable targets give the best effort found (finite, within limits,
/// `converged: false`); a non-finite target or start holds still with an infinite residual.
pub fn solve_chain(
    data: &mut MjData<Rc<MjModel>>,
    chain: &Chain,
    cfg: &IkConfig,
    q0: &[f64],
    target: &Isometry3<f64>,
) -> ChainSolution {
    let mut q = q0.to_vec();
    chain.clamp(&mut q);
    let finite = target.translation.vector.iter().all(|v| v.is_finite())
        && target.rotation.coords.iter().all(|v| v.is_finite());
    if !finite || !q.iter().all(|v| v.is_finite()) {
        // Nothing sensible to aim at (a policy emitted NaN): hold still and say so.
        let q = if q.iter().all(|v| v.is_finite()) {
            q
        } else {
            chain.nominal.clone()
        };
        return ChainSolution {
            q,
            pos_err: f64::INFINITY,
            rot_err: f64::INFINITY,
            iterations: 0,
            converged: false,
        };
    }
    let mut best = (f64::INFINITY, q.clone(), f64::INFINITY, f64::INFINITY);
    let mut iterations = 0;
    loop {
        let (pose, jac) = linearize(data, chain, &q);
        let ep = target.translation.vector - pose.translation.vector;
        let er = (target.rotation * pose.rotation.inverse()).scaled_axis();
        let (pos_err, rot_err) = (ep.norm(), er.norm());
        // Rank by the same mixed norm the least squares minimizes.
        let score = pos_err * pos_err + rot_err * rot_err;
        if score < best.0 {
            best = (score, q.clone(), pos_err, rot_err);
        }
        let converged = pos_err < cfg.tol_pos && rot_err < cfg.tol_rot;
        if converged || iterations >= cfg.max_iterations {
            let (_, q, pos_err, rot_err) = best;
            return ChainSolution {
                q,
                pos_err,
                rot_err,
                iterations,
                converged: pos_err < cfg.tol_pos && rot_err < cfg.tol_rot,
            };
        }
        iterations += 1;
        let e = Vector6::new(ep.x, ep.y, ep.z, er.x, er.y, er.z);
        let dq = step(chain, cfg, &q, jac, &e);
        let mut next = q.clone();
        for (v, d) in next.iter_mut().zip(dq.iter()) {
            *v += d;
        }
        chain.clamp(&mut next);
        if next == q {
            // Pinned at the limits with nowhere to go: the best effort is final.
            iterations = cfg.max_iterations;
        }
        q = next;
    }
}

/// One damped least-squares step with the null-space posture term; joints that the step would push past
/// a limit they sit at are frozen and the step recomputed without them. A 6-DoF chain has no null space
/// away from singularities, so there the posture term vanishes by itself.
fn step(chain: &Chain, cfg: &IkConfig, q: &[f64], mut jac: DMatrix<f64>, e: &Vector6<f64>) -> DVector<f64> {
    let n = chain.len();
    let mut frozen = vec![false; n];
    let mut dq = DVector::zeros(n);
    for _pass in 0..2 {
        for (c, &f) in frozen.iter().enumerate() {
            if f {
                jac.column_mut(c).fill(0.0);
            }
        }
        let a: SMatrix<f64, 6, 6> = SMatrix::from_iterator((&jac * jac.transpose()).iter().copied())
            + SMatrix::identity() * cfg.damping.powi(2);
        let task = match a.cholesky() {
            Some(ch) => {
                let y = ch.solve(e);
                jac.transpose() * DVector::from_column_slice(y.as_slice())
            }
            None => DVector::zeros(n),
        };
        // Exact null-space projector I − J⁺J from the SVD (rank by a small singular-value cut).
        let svd = jac.clone().svd(false, true);
        let mut proj = DMatrix::<f64>::identity(n, n);
        if let Some(vt) = svd.v_t {
            for (i, &s) in svd.singular_values.iter().enumerate() {
                if s > 1e-6 {
                    let v = vt.row(i).transpose();
                    proj -= &v * v.transpose();
                }
            }
        }
        let mut posture = DVector::zeros(n);
        for j in 0..n {
            if !frozen[j] {
                posture[j] = cfg.posture_gain * (chain.nominal[j] - q[j]);
            }
        }
        dq = task + proj * posture;
        for j in 0..n {
            if frozen[j] {
                dq[j] = 0.0;
            }
        }
        let largest = dq.amax();
        if largest > cfg.max_step {
            dq *= cfg.max_step / largest;
        }
        if !dq.iter().all(|v| v.is_finite()) {
            return DVector::zeros(n);
        }
        let mut again = false;
        for j in 0..n {
            let (lo, hi) = chain.limits[j];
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

/// An IK solver for any set of [`Chain`]s of one compiled model, on its own scratch `MjData`.
pub struct ChainIk {
    data: MjData<Rc<MjModel>>,
    chains: Vec<Chain>,
    pub config: IkConfig,
}

impl std::fmt::Debug for ChainIk {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChainIk")
            .field("chains", &self.chains.len())
            .field("config", &self.config)
            .finish()
    }
}

impl ChainIk {
    /// Every chain starts at its nominal posture in the scratch data (each solve sets its own joints).
    pub fn new(model: Rc<MjModel>, chains: Vec<Chain>) -> Self {
        let mut data = MjData::new(model);
        for c in &chains {
            c.write(&mut data, &c.nominal);
        }
        Self {
            data,
            chains,
            config: IkConfig::default(),
        }
    }

    pub fn chain(&self, i: usize) -> &Chain {
        &self.chains[i]
    }

    pub fn fk(&mut self, i: usize, q: &[f64]) -> Isometry3<f64> {
        chain_fk(&mut self.data, &self.chains[i], q)
    }

    pub fn solve(&mut self, i: usize, q0: &[f64], target: &Isometry3<f64>) -> ChainSolution {
        solve_chain(&mut self.data, &self.chains[i], &self.config, q0, target)
    }
}

/// The IK solver for both 7-DoF arms of one compiled scene: [`solve_chain`] on their [`ArmIndex`] chains.
pub struct Ik {
    data: MjData<Rc<MjModel>>,
    arms: [ArmIndex; 2],
    chains: [Chain; 2],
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
        let chains = [arms[0].chain(0), arms[1].chain(1)];
        let mut data = MjData::new(model);
        // Both arms start at their nominal postures (each solve sets its own arm's joints anyway).
        for c in &chains {
            c.write(&mut data, &c.nominal);
        }
        Ok(Self {
            data,
            arms,
            chains,
            config: IkConfig::default(),
        })
    }

    pub fn arm(&self, side: usize) -> &ArmIndex {
        &self.arms[side]
    }

    /// MuJoCo's forward kinematics: the end-effector site pose of arm `side` at joint values `q`.
    pub fn fk(&mut self, side: usize, q: &[f64; JOINTS]) -> Isometry3<f64> {
        chain_fk(&mut self.data, &self.chains[side], q)
    }

    /// Solves for joint values that put arm `side`'s end-effector site at `target`, starting from `q0`.
    /// Unreachable targets give the best effort found (finite, within limits, `converged: false`).
    pub fn solve(&mut self, side: usize, q0: &[f64; JOINTS], target: &Isometry3<f64>) -> IkSolution {
        let s = solve_chain(&mut self.data, &self.chains[side], &self.config, q0, target);
        let mut q = [0.0; JOINTS];
        q.copy_from_slice(&s.q);
        IkSolution {
            q,
            pos_err: s.pos_err,
            rot_err: s.rot_err,
            iterations: s.iterations,
            converged: s.converged,
        }
    }
}

/// The distance (metres) and rotation angle (radians) between two poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d: Vector3<f64> = a.translation.vector - b.translation.vector;
    (d.norm(), a.rotation.angle_to(&b.rotation))
}
