//! Robot model and dynamics against the Pinocchio oracle (tests/fixtures, see
//! PROVENANCE.md there) and against their own mathematical identities.
//!
//! Relative error of a quantity (a vector or matrix `a` vs the oracle `b`, one sample):
//! `max_k |a_k − b_k| / max(1, max_k |b_k|)` — absolute for small quantities, relative for
//! large ones. Tolerance 1e-9.
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::PathBuf;

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use wrenchflow_offline::model::*;
use wrenchflow_offline::model_csv::{header_line, run_model_csv, CsvError};

// ---------------------------------------------------------------- allocation counter
// Counts allocations made by the current thread while `COUNTING` is set, so parallel
// tests do not disturb each other.
struct CountingAlloc;
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.with(|a| a.set(a.get() + 1));
        }
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.with(|a| a.set(a.get() + 1));
        }
        System.realloc(ptr, layout, new_size)
    }
}
#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn count_allocs(f: impl FnOnce()) -> usize {
    ALLOCS.with(|a| a.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCS.with(|a| a.get())
}

// ---------------------------------------------------------------- fixtures
const UR5_ORACLE: &str = include_str!("fixtures/ur5_public.json");
const PANDA_ORACLE: &str = include_str!("fixtures/panda_public.json");
const UR5_URDF: &str = include_str!("../../core/robots/ur5_robot.urdf");
const PANDA_URDF: &str = include_str!("../../core/robots/panda_arm_hand.urdf");

#[derive(Deserialize)]
struct Oracle {
    header: Header,
    samples: Vec<Sample>,
}
#[derive(Deserialize)]
struct Header {
    tool_frame: String,
    joint_names: Vec<String>,
    gravity: [f64; 3],
}
#[derive(Deserialize)]
struct Sample {
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
    tau: Vec<f64>,
    g: Vec<f64>,
    #[serde(rename = "Cqd")]
    cqd: Vec<f64>,
    #[serde(rename = "M")]
    m: Vec<Vec<f64>>,
    tool_pos: Vec<f64>,
    #[serde(rename = "tool_R")]
    tool_r: Vec<Vec<f64>>,
    #[serde(rename = "J")]
    j: Vec<Vec<f64>>,
}

/// Tolerance on `tool_R` only. The oracle's rotations are off by a rotation of
/// 0.97e-7 … 1.05e-7 rad about the tool's z axis (in every sample of both robots), while
/// tool_pos, J, M, τ agree to ~1e-15: an artefact of the oracle, not of this model — MuJoCo
/// on the same URDF shows the same 1e-7 (shared/oracle/*_mujoco_vs_pinocchio.json,
/// "max_abs(site R - tool_R)" ≈ 9.96e-8) and the FK here is checked exactly against the
/// Jacobian.
const TOOL_R_TOL: f64 = 2e-7;

fn oracle(text: &str) -> Oracle {
    serde_json::from_str(text).expect("fixture parses")
}

fn rel_err(a: impl IntoIterator<Item = f64>, b: impl IntoIterator<Item = f64>) -> f64 {
    let (a, b): (Vec<f64>, Vec<f64>) = (a.into_iter().collect(), b.into_iter().collect());
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max) / scale
}

fn mat_rows(m: &DMatrix<f64>) -> Vec<f64> {
    (0..m.nrows()).flat_map(|i| (0..m.ncols()).map(move |j| m[(i, j)])).collect()
}

fn check_oracle(text: &str, urdf: &str) {
    let o = oracle(text);
    let model = Model::from_urdf_str(urdf, &o.header.tool_frame).unwrap();
    assert_eq!(model.joint_names, o.header.joint_names);
    assert_eq!(model.gravity, Vector3::from(o.header.gravity));
    let n = model.nv;
    let mut data = Data::new(&model);
    let mut jac = DMatrix::zeros(6, n);
    let mut worst = [0.0f64; 7];
    for (k, s) in o.samples.iter().enumerate() {
        let errs = [
            rel_err(rnea(&model, &mut data, &s.q, &s.qd, &s.qdd).iter().copied(), s.tau.iter().copied()),
            rel_err(gravity(&model, &mut data, &s.q).iter().copied(), s.g.iter().copied()),
            rel_err(coriolis_times_qd(&model, &mut data, &s.q, &s.qd).iter().copied(), s.cqd.iter().copied()),
            rel_err(mat_rows(crba(&model, &mut data, &s.q)), s.m.iter().flatten().copied()),
            {
                forward_kinematics(&model, &mut data, &s.q);
                let (p, _) = tool_pose(&model, &data);
                rel_err(p.iter().copied(), s.tool_pos.iter().copied())
            },
            {
                let (_, r) = tool_pose(&model, &data);
                let ro = Matrix3::from_fn(|i, j| s.tool_r[i][j]);
                // The oracle's tool_R differs from the exact product of the URDF rotations
                // by a rotation of ~1e-7 rad about the tool z axis (= the last joint's axis
                // on both arms), nothing else: see TOOL_R_TOL. Check that shape strictly.
                let d = Rotation3::from_matrix_unchecked(r.transpose() * ro).scaled_axis();
                assert!(d.x.abs() < 1e-12 && d.y.abs() < 1e-12 && d.z.abs() < TOOL_R_TOL, "sample {k}: tool_R offset {d:?}");
                rel_err((0..3).flat_map(|i| (0..3).map(move |j| r[(i, j)])), s.tool_r.iter().flatten().copied())
            },
            {
                tool_jacobian(&model, &mut data, &s.q, &mut jac);
                rel_err(mat_rows(&jac), s.j.iter().flatten().copied())
            },
        ];
        for (w, e) in worst.iter_mut().zip(errs) {
            *w = w.max(e);
        }
        let names = ["tau", "g", "Cqd", "M", "tool_pos", "tool_R", "J"];
        let tols = [1e-9, 1e-9, 1e-9, 1e-9, 1e-9, TOOL_R_TOL, 1e-9];
        for ((name, e), tol) in names.iter().zip(errs).zip(tols) {
            assert!(e <= tol, "{}: sample {k}: {name} relative error {e:e}", o.header.tool_frame);
        }
    }
    let worst: Vec<String> = worst.iter().map(|e| format!("{e:.1e}")).collect();
    eprintln!("{} worst relative errors [tau, g, Cqd, M, pos, R, J]: {worst:?}", model.name);
}

#[test]
fn oracle_ur5() {
    check_oracle(UR5_ORACLE, UR5_URDF);
}

#[test]
fn oracle_panda() {
    check_oracle(PANDA_ORACLE, PANDA_URDF);
}

// ---------------------------------------------------------------- identities
fn models() -> Vec<Model> {
    vec![Model::from_urdf_str(UR5_URDF, "tool0").unwrap(), Model::from_urdf_str(PANDA_URDF, "panda_hand_tcp").unwrap()]
}

fn random_state(model: &Model, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = model.nv;
    let q = (0..n)
        .map(|i| {
            let (lo, hi) = (model.lower_limits[i].max(-3.0), model.upper_limits[i].min(3.0));
            rng.gen_range(lo..hi)
        })
        .collect();
    let qd = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let qdd = (0..n).map(|_| rng.gen_range(-5.0..5.0)).collect();
    (q, qd, qdd)
}

#[test]
fn mass_matrix_symmetric_positive_definite() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for model in models() {
        let mut data = Data::new(&model);
        for _ in 0..50 {
            let (q, qd, qdd) = random_state(&model, &mut rng);
            let m = crba(&model, &mut data, &q).clone();
            assert!((&m - m.transpose()).amax() == 0.0, "M must be exactly symmetric");
            let eig = m.clone().symmetric_eigenvalues();
            assert!(eig.min() > 1e-6, "M not positive definite: {eig}");
            // M q̈ + C q̇ + g = τ
            let tau = rnea(&model, &mut data, &q, &qd, &qdd).clone();
            let nle = nonlinear_effects(&model, &mut data, &q, &qd).clone();
            let qddv = DVector::from_column_slice(&qdd);
            assert!((&m * qddv + nle - tau).amax() < 1e-10);
        }
    }
}

/// Finite-difference derivative of M along direction `dir`.
fn dm_dir(model: &Model, data: &mut Data, q: &[f64], dir: &[f64], h: f64) -> DMatrix<f64> {
    let qp: Vec<f64> = q.iter().zip(dir).map(|(a, d)| a + h * d).collect();
    let qm: Vec<f64> = q.iter().zip(dir).map(|(a, d)| a - h * d).collect();
    let mp = crba(model, data, &qp).clone();
    let mm = crba(model, data, &qm).clone();
    (mp - mm) / (2.0 * h)
}

#[test]
fn coriolis_matrix_is_christoffel_consistent() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for model in models() {
        let n = model.nv;
        let mut data = Data::new(&model);
        for _ in 0..10 {
            let (q, qd, _) = random_state(&model, &mut rng);
            let c = coriolis_matrix(&model, &mut data, &q, &qd).clone();
            // C q̇ = RNEA velocity terms.
            let cqd = coriolis_times_qd(&model, &mut data, &q, &qd).clone();
            assert!((&c * DVector::from_column_slice(&qd) - &cqd).amax() < 1e-10);
            // Ṁ − 2C skew-symmetric, Ṁ by central differences along q̇.
            let mdot = dm_dir(&model, &mut data, &q, &qd, 1e-6);
            let nmat = &mdot - &c * 2.0;
            let skew_err = (&nmat + nmat.transpose()).amax();
            assert!(skew_err < 1e-6, "{}: Ṁ − 2C not skew: {skew_err:e}", model.name);
            // Christoffel symbols of the first kind: C_ij = Σ_k ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk) q̇_k.
            let dm: Vec<DMatrix<f64>> = (0..n)
                .map(|k| {
                    let e: Vec<f64> = (0..n).map(|i| if i == k { 1.0 } else { 0.0 }).collect();
                    dm_dir(&model, &mut data, &q, &e, 1e-6)
                })
                .collect();
            let mut cc = DMatrix::zeros(n, n);
            for i in 0..n {
                for j in 0..n {
                    cc[(i, j)] = (0..n).map(|k| 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]) * qd[k]).sum::<f64>();
                }
            }
            let err = (&c - &cc).amax();
            assert!(err < 1e-6, "{}: C differs from the Christoffel matrix by {err:e}", model.name);
            // Cᵀ q̇
            let ctqd = coriolis_transpose_times_qd(&model, &mut data, &q, &qd).clone();
            assert!((ctqd - c.transpose() * DVector::from_column_slice(&qd)).amax() < 1e-12);
        }
    }
}

#[test]
fn forward_dynamics_inverts_rnea() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for model in models() {
        let n = model.nv;
        let mut data = Data::new(&model);
        for _ in 0..50 {
            let (q, qd, qdd) = random_state(&model, &mut rng);
            let tau: Vec<f64> = rnea(&model, &mut data, &q, &qd, &qdd).iter().copied().collect();
            let a = forward_dynamics(&model, &mut data, &q, &qd, &tau).clone();
            let err = rel_err(a.iter().copied(), qdd.iter().copied());
            assert!(err < 1e-9, "{}: forward dynamics error {err:e}", model.name);
            // External torque: motor torque from rnea_with_external + tau_ext gives qdd back.
            let ext: Vec<f64> = (0..n).map(|_| rng.gen_range(-5.0..5.0)).collect();
            let motor: Vec<f64> = rnea_with_external(&model, &mut data, &q, &qd, &qdd, &ext).iter().copied().collect();
            let a2 = forward_dynamics_with_external(&model, &mut data, &q, &qd, &motor, &ext).clone();
            assert!(rel_err(a2.iter().copied(), qdd.iter().copied()) < 1e-9);
        }
    }
}

#[test]
fn jacobian_matches_finite_differences_of_kinematics() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for model in models() {
        let n = model.nv;
        let mut data = Data::new(&model);
        let mut jac = DMatrix::zeros(6, n);
        for _ in 0..20 {
            let (q, _, _) = random_state(&model, &mut rng);
            for fid in [model.tool_frame, model.frames.len() / 2] {
                frame_jacobian(&model, &mut data, &q, fid, &mut jac);
                let h = 1e-6;
                for j in 0..n {
                    let mut qp = q.clone();
                    qp[j] += h;
                    let mut qm = q.clone();
                    qm[j] -= h;
                    forward_kinematics(&model, &mut data, &qp);
                    let (pp, rp) = frame_placement(&model, &data, fid);
                    forward_kinematics(&model, &mut data, &qm);
                    let (pm, rm) = frame_placement(&model, &data, fid);
                    let v = (pp - pm) / (2.0 * h);
                    // vee of the skew part: exact to O(h²), unlike acos-based log for tiny angles.
                    let a = rp * rm.transpose();
                    let w = Vector3::new(a[(2, 1)] - a[(1, 2)], a[(0, 2)] - a[(2, 0)], a[(1, 0)] - a[(0, 1)]) / (4.0 * h);
                    for r in 0..3 {
                        assert!((jac[(r, j)] - v[r]).abs() < 1e-7, "{} frame {fid} J[{r},{j}]", model.name);
                        assert!((jac[(r + 3, j)] - w[r]).abs() < 1e-7, "{} frame {fid} J[{},{j}]", model.name, r + 3);
                    }
                }
            }
        }
    }
}

#[test]
fn algorithms_do_not_allocate_after_data_new() {
    for model in models() {
        let n = model.nv;
        let mut data = Data::new(&model);
        let mut jac = DMatrix::zeros(6, n);
        let q: Vec<f64> = (0..n).map(|i| 0.1 * i as f64 - 0.2).collect();
        let qd: Vec<f64> = (0..n).map(|i| 0.3 - 0.05 * i as f64).collect();
        let qdd: Vec<f64> = (0..n).map(|i| 0.5 * i as f64).collect();
        let allocs = count_allocs(|| {
            forward_kinematics(&model, &mut data, &q);
            let _ = frame_placement(&model, &data, 0);
            let _ = tool_pose(&model, &data);
            frame_jacobian(&model, &mut data, &q, model.tool_frame, &mut jac);
            tool_jacobian(&model, &mut data, &q, &mut jac);
            rnea(&model, &mut data, &q, &qd, &qdd);
            rnea_with_external(&model, &mut data, &q, &qd, &qdd, &qdd);
            gravity(&model, &mut data, &q);
            nonlinear_effects(&model, &mut data, &q, &qd);
            coriolis_times_qd(&model, &mut data, &q, &qd);
            crba(&model, &mut data, &q);
            coriolis_matrix(&model, &mut data, &q, &qd);
            coriolis_transpose_times_qd(&model, &mut data, &q, &qd);
            forward_dynamics(&model, &mut data, &q, &qd, &qdd);
            forward_dynamics_with_external(&model, &mut data, &q, &qd, &qdd, &qd);
            aba(&model, &mut data, &q, &qd, &qdd);
            let _ = friction_torque(&Friction::default(), 0.3);
        });
        assert_eq!(allocs, 0, "{}: {allocs} allocations in the algorithms", model.name);
    }
}

// ---------------------------------------------------------------- payload, scaling
#[test]
fn payload_equals_an_extra_fixed_body() {
    let payload = Payload {
        mass: 1.7,
        com: [0.02, -0.01, 0.05],
        inertia: [[0.004, 0.0002, -0.0001], [0.0002, 0.005, 0.0003], [-0.0001, 0.0003, 0.003]],
    };
    for (urdf, tool) in [(UR5_URDF, "tool0"), (PANDA_URDF, "panda_hand_tcp")] {
        let i = payload.inertia;
        let extra = format!(
            r#"<link name="payload"><inertial><origin xyz="{} {} {}" rpy="0 0 0"/><mass value="{}"/>
               <inertia ixx="{}" ixy="{}" ixz="{}" iyy="{}" iyz="{}" izz="{}"/></inertial></link>
               <joint name="payload_joint" type="fixed"><parent link="{tool}"/><child link="payload"/>
               <origin xyz="0 0 0" rpy="0 0 0"/></joint></robot>"#,
            payload.com[0], payload.com[1], payload.com[2], payload.mass, i[0][0], i[0][1], i[0][2], i[1][1], i[1][2], i[2][2]
        );
        let urdf_with = urdf.replace("</robot>", &extra);
        let reference = Model::from_urdf_str(&urdf_with, tool).unwrap();
        let base = Model::from_urdf_str(urdf, tool).unwrap();
        let with = base.with_payload(&payload).unwrap();
        assert!(reference.frame_id("payload").is_some());
        let mut d1 = Data::new(&with);
        let mut d2 = Data::new(&reference);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..10 {
            let (q, qd, qdd) = random_state(&with, &mut rng);
            let a = rnea(&with, &mut d1, &q, &qd, &qdd).clone();
            let b = rnea(&reference, &mut d2, &q, &qd, &qdd).clone();
            assert!(rel_err(a.iter().copied(), b.iter().copied()) < 1e-12);
            let a = crba(&with, &mut d1, &q).clone();
            let b = crba(&reference, &mut d2, &q).clone();
            assert!((a - b).amax() < 1e-12);
        }
        // The payload changes gravity torques by J_comᵀ m g.
        assert!((with.moving_mass() - base.moving_mass() - payload.mass).abs() < 1e-12);
    }
    let bad = Payload { mass: f64::NAN, ..payload };
    assert!(models()[0].with_payload(&bad).is_err());
    let neg = Payload { mass: -1.0, ..payload };
    assert!(models()[0].with_payload(&neg).is_err());
}

#[test]
fn scaled_link_masses() {
    for model in models() {
        let n = model.nv;
        let same = model.with_scaled_link_masses(&vec![1.0; n]).unwrap();
        assert_eq!(same, model);
        let double = model.with_scaled_link_masses(&vec![2.0; n]).unwrap();
        let mut d1 = Data::new(&model);
        let mut d2 = Data::new(&double);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (q, qd, qdd) = random_state(&model, &mut rng);
        let a = rnea(&model, &mut d1, &q, &qd, &qdd).clone() * 2.0;
        let b = rnea(&double, &mut d2, &q, &qd, &qdd).clone();
        assert!((a - b).amax() < 1e-10);
        // Scaling only the last body changes only what it carries.
        let mut f = vec![1.0; n];
        f[n - 1] = 1.5;
        let last = model.with_scaled_link_masses(&f).unwrap();
        assert!((last.inertias[n - 1].mass - 1.5 * model.inertias[n - 1].mass).abs() < 1e-12);
        assert_eq!(last.inertias[0], model.inertias[0]);
        assert!(model.with_scaled_link_masses(&[1.0]).is_err());
        let mut neg = vec![1.0; n];
        neg[0] = -1.0;
        let e = model.with_scaled_link_masses(&neg).unwrap_err().to_string();
        assert!(e.contains(&model.joint_names[0]), "{e}");
    }
}

// ---------------------------------------------------------------- URDF handling
#[test]
fn urdf_frames_and_limits() {
    let m = Model::from_urdf_str(UR5_URDF, "tool0").unwrap();
    assert_eq!(m.nv, 6);
    for name in ["world", "base_link", "base", "shoulder_link", "wrist_3_link", "ee_link", "tool0"] {
        assert!(m.frame_id(name).is_some(), "frame {name}");
    }
    assert_eq!(m.frames[m.tool_frame].name, "tool0");
    assert_eq!(m.frames[m.frame_id("world").unwrap()].parent_joint, None);
    assert_eq!(m.frames[m.tool_frame].parent_joint, Some(5));
    #[allow(clippy::approx_constant)] // the URDF's own digits
    let lower = -3.14159265359;
    assert_eq!(m.lower_limits[2], lower);
    assert_eq!(m.effort_limits[5], 28.0);
    assert_eq!(m.frame_id("nope"), None);
    // Panda: hand mass merged into link 7's body.
    let p = Model::from_urdf_str(PANDA_URDF, "panda_hand_tcp").unwrap();
    assert!((p.inertias[6].mass - (0.735522 + 0.73)).abs() < 1e-12);
    assert_eq!(p.joint_types, vec![JointType::Revolute; 7]);
}

const TWO_LINK: &str = r#"<robot name="two">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0 0 0.5" rpy="0 0 0"/><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.01"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0 0 0.5" rpy="0 0 0"/><mass value="MASS2"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.01"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/><origin xyz="0 0 1" rpy="0 0 0"/><axis xyz="0 0 2"/><limit lower="-0.5" upper="0.5" effort="100" velocity="1"/></joint>
  <joint name="tipj" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0 0 1" rpy="0 0 0"/></joint>
  EXTRA
</robot>"#;

fn two_link(mass2: &str, extra: &str) -> String {
    TWO_LINK.replace("MASS2", mass2).replace("EXTRA", extra)
}

#[test]
fn urdf_prismatic_and_continuous_joints() {
    let m = Model::from_urdf_str(&two_link("2", ""), "tip").unwrap();
    assert_eq!(m.joint_types, vec![JointType::Continuous, JointType::Prismatic]);
    assert_eq!(m.lower_limits[0], f64::NEG_INFINITY);
    assert_eq!(m.axes[1], Vector3::new(0.0, 0.0, 1.0)); // normalised
    let mut d = Data::new(&m);
    // Arm pointing up (q1 = 0): gravity torque on j1 is 0, prismatic j2 carries m2·g.
    let g = gravity(&m, &mut d, &[0.0, 0.2]).clone();
    assert!(g[0].abs() < 1e-12);
    assert!((g[1] - 2.0 * 9.81).abs() < 1e-12);
    forward_kinematics(&m, &mut d, &[0.0, 0.2]);
    let (p, r) = tool_pose(&m, &d);
    assert!((p - Vector3::new(0.0, 0.0, 2.3)).norm() < 1e-12);
    assert_eq!(r, Matrix3::identity());
    // Horizontal (q1 = π/2): j1 carries the full moment m1·g·0.5 + m2·g·(1.5 + q2).
    let g = gravity(&m, &mut d, &[std::f64::consts::FRAC_PI_2, 0.2]).clone();
    assert!((g[0].abs() - (9.81 * 0.5 + 2.0 * 9.81 * 1.7)).abs() < 1e-9, "{g}");
}

#[test]
fn urdf_errors_name_what_and_where() {
    let e = Model::from_urdf_str("<robot name='x'><link name='a'>", "a").unwrap_err();
    assert!(matches!(e, ModelError::Parse(_)), "{e}");
    let e = Model::from_urdf_str("not xml at all", "a").unwrap_err();
    assert!(matches!(e, ModelError::Parse(_)), "{e}");

    let e = Model::from_urdf_str(UR5_URDF, "tool_nope").unwrap_err();
    assert!(e.to_string().contains("tool_nope"), "{e}");

    // A massive sub-tree behind a moving joint is a branch.
    let finger = r#"<link name="finger"><inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>
      <joint name="finger_joint" type="prismatic"><parent link="l2"/><child link="finger"/><axis xyz="1 0 0"/><limit lower="0" upper="0.04" effort="10" velocity="0.1"/></joint>"#;
    let e = Model::from_urdf_str(&two_link("2", finger), "tip").unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, ModelError::Branching { .. }) && s.contains("finger_joint") && s.contains("l2"), "{s}");
    // … but a massless one is ignored, and a fixed massive one is merged.
    let massless = finger.replace("0.1\"", "0\"");
    let m = Model::from_urdf_str(&two_link("2", &massless), "tip").unwrap();
    assert_eq!(m.nv, 2);
    let fixed = finger.replace("type=\"prismatic\"", "type=\"fixed\"");
    let m = Model::from_urdf_str(&two_link("2", &fixed), "tip").unwrap();
    assert!((m.inertias[1].mass - 2.1).abs() < 1e-12);
    assert!(m.frame_id("finger").is_some());

    // Non-finite numbers name the link / joint.
    let e = Model::from_urdf_str(&two_link("nan", ""), "tip").unwrap_err().to_string();
    assert!(e.contains("l2") && e.contains("mass"), "{e}");
    let e = Model::from_urdf_str(&two_link("2", "").replace("0 0 1\" rpy", "0 0 inf\" rpy"), "tip").unwrap_err().to_string();
    assert!(e.contains("j2") && e.contains("origin"), "{e}");
    let e = Model::from_urdf_str(&two_link("-1", ""), "tip").unwrap_err().to_string();
    assert!(e.contains("l2") && e.contains("negative"), "{e}");

    // Unsupported joint type on the chain.
    let e = Model::from_urdf_str(&two_link("2", "").replace("type=\"continuous\"", "type=\"floating\""), "tip").unwrap_err().to_string();
    assert!(e.contains("j1") && e.contains("not supported"), "{e}");
    // Zero axis.
    let e = Model::from_urdf_str(&two_link("2", "").replace("0 0 2", "0 0 0"), "tip").unwrap_err().to_string();
    assert!(e.contains("j2") && e.contains("axis"), "{e}");
    // A link with two parents.
    let twice = r#"<joint name="again" type="fixed"><parent link="base"/><child link="l2"/></joint>"#;
    let e = Model::from_urdf_str(&two_link("2", twice), "tip").unwrap_err().to_string();
    assert!(e.contains("l2") && e.contains("two parent joints"), "{e}");
    // A massive link not connected to the tree.
    let island =
        r#"<link name="island"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>"#;
    let e = Model::from_urdf_str(&two_link("2", island), "tip").unwrap_err().to_string();
    assert!(e.contains("island"), "{e}");
    // Tool fixed to the base: no moving joint.
    let e = Model::from_urdf_str(&two_link("2", ""), "base").unwrap_err().to_string();
    assert!(e.contains("no moving joint"), "{e}");
}

// ---------------------------------------------------------------- robot config
#[test]
fn presets_load() {
    let ur5 = Robot::load("ur5").unwrap();
    assert_eq!(ur5.n(), 6);
    assert_eq!(ur5.config.joints.len(), 6);
    assert!((ur5.config.joints[1].drive_gain - 10.70623).abs() < 1e-12);
    assert_eq!(ur5.model.joint_names, Model::from_urdf_str(UR5_URDF, "tool0").unwrap().joint_names);
    let panda = Robot::load("panda").unwrap();
    assert_eq!(panda.n(), 7);
    assert_eq!(panda.config.joints[3].position_max, Some(-0.0698));
    assert!(panda.config.joints.iter().all(|j| j.drive_gain == 1.0 && j.friction.sigmoid.is_some()));
    let mut tf = [1.0; 7];
    panda.friction_torques(&[0.0; 7], &mut tf);
    assert!(tf.iter().all(|t| t.abs() < 1e-15));
    panda.friction_torques(&[1.0; 7], &mut tf);
    assert!(tf.iter().all(|t| *t > 0.0));
    // The same files load from disk (relative URDF path).
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../core/robots/panda.toml");
    let disk = Robot::load(path.to_str().unwrap()).unwrap();
    assert_eq!(disk.model, panda.model);
    assert_eq!(disk.config, panda.config);
    assert!(matches!(Robot::load("kuka"), Err(ConfigError::UnknownSpec(_))));
}

#[test]
fn bare_urdf_robot() {
    let dir = tmpdir("bare");
    let p = dir.join("ur5.urdf");
    std::fs::write(&p, UR5_URDF).unwrap();
    let r = Robot::from_urdf(&p, "tool0").unwrap();
    assert!(r.config.joints.iter().all(|j| j.drive_gain == 1.0 && j.friction == Friction::default()));
    assert_eq!(r.config.joints[0].torque_limit, Some(150.0));
    let e = Robot::from_urdf(&dir.join("missing.urdf"), "tool0").unwrap_err().to_string();
    assert!(e.contains("missing.urdf"), "{e}");
}

#[test]
fn config_errors_name_file_and_field() {
    let base = r#"name = "two"
urdf = "builtin:ur5_robot.urdf"
tool_frame = "tool0"
"#;
    let ok = Robot::from_toml_str(base, "ok.toml", None).unwrap();
    assert_eq!(ok.n(), 6);

    let e = Robot::from_toml_str(&format!("{base}[[joints]]\ndrive_gain = 1.0\n"), "short.toml", None).unwrap_err().to_string();
    assert!(e.contains("short.toml") && e.contains("joints") && e.contains("6"), "{e}");

    let joints: String =
        (0..6).map(|i| if i == 2 { "[[joints]]\ndrive_gain = 0.0\n".to_string() } else { "[[joints]]\n".to_string() }).collect();
    let e = Robot::from_toml_str(&format!("{base}{joints}"), "gain.toml", None).unwrap_err().to_string();
    assert!(e.contains("gain.toml") && e.contains("joints[2].drive_gain"), "{e}");

    let joints: String = (0..6)
        .map(|i| if i == 4 { "[[joints]]\nfriction = { viscous_neg = -1.0 }\n".to_string() } else { "[[joints]]\n".to_string() })
        .collect();
    let e = Robot::from_toml_str(&format!("{base}{joints}"), "fric.toml", None).unwrap_err().to_string();
    assert!(e.contains("fric.toml") && e.contains("joints[4].friction") && e.contains("viscous_neg"), "{e}");

    let joints: String =
        (0..6).map(|i| if i == 0 { "[[joints]]\nname = \"elbow_joint\"\n".to_string() } else { "[[joints]]\n".to_string() }).collect();
    let e = Robot::from_toml_str(&format!("{base}{joints}"), "name.toml", None).unwrap_err().to_string();
    assert!(e.contains("joints[0].name") && e.contains("shoulder_pan_joint"), "{e}");

    let e = Robot::from_toml_str(&format!("{base}colour = 3\n"), "unknown.toml", None).unwrap_err().to_string();
    assert!(e.contains("unknown.toml") && e.contains("colour"), "{e}");

    let e = Robot::from_toml_str(&format!("{base}gravity = [0.0, 0.0]\n"), "grav.toml", None).unwrap_err().to_string();
    assert!(e.contains("grav.toml") && e.contains("gravity"), "{e}");

    let e = Robot::from_toml_str(&base.replace("tool0", "tool9"), "tool.toml", None).unwrap_err().to_string();
    assert!(e.contains("tool.toml") && e.contains("tool9"), "{e}");

    let e = Robot::from_toml_str(&base.replace("builtin:ur5_robot.urdf", "nothere.urdf"), "rel.toml", Some(&tmpdir("rel")))
        .unwrap_err()
        .to_string();
    assert!(e.contains("rel.toml") && e.contains("urdf") && e.contains("nothere.urdf"), "{e}");

    let e = Robot::from_toml_str(&format!("{base}[payload]\nmass = -2.0\n"), "pay.toml", None).unwrap_err().to_string();
    assert!(e.contains("pay.toml") && e.contains("payload"), "{e}");

    // A payload in the config is attached.
    let with = Robot::from_toml_str(&format!("{base}[payload]\nmass = 2.0\ncom = [0.0, 0.0, 0.1]\n"), "p.toml", None).unwrap();
    assert!((with.model.moving_mass() - ok.model.moving_mass() - 2.0).abs() < 1e-12);
    let g = [0.0, 0.0, -3.7];
    let mars = Robot::from_toml_str(&format!("{base}gravity = [0.0, 0.0, -3.7]\n"), "m.toml", None).unwrap();
    assert_eq!(mars.model.gravity, Vector3::from(g));
}

// ---------------------------------------------------------------- model_csv
fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("wrenchflow-core-oracle-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn model_csv_round_trip() {
    let o = oracle(UR5_ORACLE);
    let robot = Robot::load("ur5").unwrap();
    let n = 6;
    let dir = tmpdir("csv");
    let input = dir.join("in.csv");
    let output = dir.join("out.csv");
    // Columns shuffled, one extra column.
    let mut cols: Vec<String> = vec!["t".into()];
    for i in (1..=n).rev() {
        cols.push(format!("qdd_{i}"));
        cols.push(format!("q_{i}"));
        cols.push(format!("qd_{i}"));
    }
    let mut text = cols.join(",") + "\n";
    for (k, s) in o.samples.iter().enumerate() {
        let mut row = vec![format!("{}", k as f64 * 0.008)];
        for i in (0..n).rev() {
            row.push(format!("{:?}", s.qdd[i]));
            row.push(format!("{:?}", s.q[i]));
            row.push(format!("{:?}", s.qd[i]));
        }
        text += &(row.join(",") + "\n");
    }
    std::fs::write(&input, text).unwrap();
    let rows = run_model_csv(&robot, &input, &output).unwrap();
    assert_eq!(rows, o.samples.len());

    let mut rdr = csv::Reader::from_path(&output).unwrap();
    let headers: Vec<String> = rdr.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(headers.join(",") + "\n", header_line(n));
    assert_eq!(headers.len(), 3 * n + n * n + 6 * n + 3 + 9);
    let col = |name: &str| headers.iter().position(|h| h == name).unwrap();
    let model = &robot.model;
    let mut data = Data::new(model);
    for (rec, s) in rdr.records().zip(&o.samples) {
        let rec = rec.unwrap();
        let v = |name: &str| -> f64 { rec[col(name)].parse().unwrap() };
        // Bit-exact with the in-process algorithms (shortest round-trip formatting)…
        let tau = rnea(model, &mut data, &s.q, &s.qd, &s.qdd).clone();
        for i in 0..n {
            assert_eq!(v(&format!("tau_{}", i + 1)), tau[i]);
        }
        // … and within tolerance of the oracle.
        assert!(rel_err((1..=n).map(|i| v(&format!("g_{i}"))), s.g.iter().copied()) < 1e-9);
        assert!(rel_err((1..=n).map(|i| v(&format!("c_{i}"))), s.cqd.iter().copied()) < 1e-9);
        assert!(
            rel_err(
                (1..=n).flat_map(|i| (1..=n).map(move |j| (i, j))).map(|(i, j)| v(&format!("M_{i}_{j}"))),
                s.m.iter().flatten().copied()
            ) < 1e-9
        );
        assert!(
            rel_err(
                (1..=6).flat_map(|r| (1..=n).map(move |c| (r, c))).map(|(r, c)| v(&format!("J_{r}_{c}"))),
                s.j.iter().flatten().copied()
            ) < 1e-9
        );
        assert!(rel_err(["x", "y", "z"].map(&v), s.tool_pos.iter().copied()) < 1e-9);
        assert!(
            rel_err(
                (1..=3).flat_map(|r| (1..=3).map(move |c| (r, c))).map(|(r, c)| v(&format!("r_{r}{c}"))),
                s.tool_r.iter().flatten().copied()
            ) < TOOL_R_TOL
        );
    }
}

#[test]
fn model_csv_errors_name_file_line_and_column() {
    let robot = Robot::load("ur5").unwrap();
    let dir = tmpdir("csverr");
    let header: Vec<String> = ["q", "qd", "qdd"].iter().flat_map(|f| (1..=6).map(move |i| format!("{f}_{i}"))).collect();
    let good_row = vec!["0.1"; 18].join(",");
    let out = dir.join("out.csv");

    // Bad cell on the second data row (line 3), column qd_2.
    let mut bad = vec!["0.1"; 18];
    bad[7] = "abc";
    let input = dir.join("bad_cell.csv");
    std::fs::write(&input, format!("{}\n{good_row}\n{}\n", header.join(","), bad.join(","))).unwrap();
    let e = run_model_csv(&robot, &input, &out).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, CsvError::Cell { line: 3, .. }) && s.contains("bad_cell.csv") && s.contains("qd_2") && s.contains("abc"), "{s}");

    // Non-finite cell.
    let mut nan = vec!["0.1"; 18];
    nan[17] = "NaN";
    let input = dir.join("nan_cell.csv");
    std::fs::write(&input, format!("{}\n{}\n", header.join(","), nan.join(","))).unwrap();
    let s = run_model_csv(&robot, &input, &out).unwrap_err().to_string();
    assert!(s.contains("nan_cell.csv") && s.contains("line 2") && s.contains("qdd_6") && s.contains("not finite"), "{s}");

    // Missing column.
    let input = dir.join("missing.csv");
    std::fs::write(&input, format!("{}\n", header[..17].join(","))).unwrap();
    let e = run_model_csv(&robot, &input, &out).unwrap_err();
    let s = e.to_string();
    assert!(matches!(e, CsvError::MissingColumn { .. }) && s.contains("missing.csv") && s.contains("qdd_6"), "{s}");

    // Short row.
    let input = dir.join("short.csv");
    std::fs::write(&input, format!("{}\n{good_row}\n0.1,0.2\n", header.join(","))).unwrap();
    let s = run_model_csv(&robot, &input, &out).unwrap_err().to_string();
    assert!(s.contains("short.csv") && s.contains("line 3"), "{s}");

    // Missing input file.
    let s = run_model_csv(&robot, &dir.join("nope.csv"), &out).unwrap_err().to_string();
    assert!(s.contains("nope.csv"), "{s}");
}
