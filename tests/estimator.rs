//! The hand-force estimator F = -(J^T)^+ (tau - tau_g): its arm-chain kinematics against the
//! whole-tree dynamics (itself checked against Pinocchio), the round trip tau = tau_g - J^T F
//! back to F in newtons around the paper's configurations C1-C5, and the singularity flag.

use fame::dynamics::{self, Data, KinematicChain};
use fame::estimator::{BimanualEstimator, EstimatorConfig, HandForceEstimator, gravity_in_frame};
use fame::model::{JointTables, RobotModel, urdf};
use nalgebra::{DMatrix, Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

fn random_rotation(rng: &mut StdRng) -> UnitQuaternion<f64> {
    let q = nalgebra::Quaternion::new(
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
        rng.random::<f64>() - 0.5,
    );
    UnitQuaternion::from_quaternion(q)
}

fn random_pose(model: &RobotModel, rng: &mut StdRng) -> Vec<f64> {
    model.joints.iter().map(|j| rng.random_range(j.limits.lower_rad..j.limits.upper_rad)).collect()
}

/// A random force with magnitude up to `max_n`, isotropic direction.
fn random_force(rng: &mut StdRng, max_n: f64) -> Vector3<f64> {
    loop {
        let v = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if v.norm() > 1e-3 && v.norm() <= 1.0 {
            return v.normalize() * rng.random_range(0.0..max_n);
        }
    }
}

#[test]
fn arm_chain_matches_the_whole_tree() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let mut data = Data::new(model);
    let mut jac = DMatrix::zeros(3, model.nv());
    let torso = model.body_index("torso_link").unwrap();
    let mut rng = StdRng::seed_from_u64(11);
    for hand in ["left_hand_point", "right_hand_point"] {
        let chain = KinematicChain::new(model, "torso_link", hand).unwrap();
        let mut chain_data = chain.data();
        let mut q_arm = vec![0.0; chain.len()];
        let frame = model.frame_index(hand).unwrap();
        for _ in 0..200 {
            let base = Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.0), random_rotation(&mut rng));
            let q = random_pose(model, &mut rng);
            let tau_g = dynamics::gravity_torques(model, &mut data, &base, &q, &GRAVITY).clone();
            let world_from_torso = data.world_from_body[torso];
            chain.gather(&q, &mut q_arm);
            chain.forward(&mut chain_data, &q_arm);
            let g_torso = gravity_in_frame(&world_from_torso.rotation, &GRAVITY);
            chain.gravity_torques(&mut chain_data, &g_torso);
            for (k, &j) in chain.joints.iter().enumerate() {
                assert!((chain_data.gravity_torques[k] - tau_g[6 + j]).abs() < 1e-10, "{hand} joint {j}");
            }
            // The tip pose and the Jacobian, rotated to the world, are the whole tree's.
            let tip_world = world_from_torso * chain_data.root_from_tip;
            let frame_world = dynamics::frame_placement(model, &data, frame);
            assert!((tip_world.translation.vector - frame_world.translation.vector).norm() < 1e-12);
            dynamics::frame_jacobian(model, &data, frame, &mut jac, None);
            for (k, &j) in chain.joints.iter().enumerate() {
                let ours = world_from_torso.rotation * chain_data.linear_jacobian.column(k).into_owned();
                assert!((ours - jac.column(6 + j)).norm() < 1e-12, "{hand} column {j}");
            }
        }
    }
    assert_eq!(tables.groups.left_arm, KinematicChain::new(model, "torso_link", "left_hand_point").unwrap().joints);
}

/// Random poses in and around C1-C5 (each upper-body joint within +-0.25 rad of the preset),
/// random forces up to 60 N on each hand: the estimate returns the force to 1e-6 N.
#[test]
fn round_trip_recovers_forces_around_c1_to_c5() {
    let model = urdf::h12();
    let tables = JointTables::h12();
    let mut estimator = BimanualEstimator::h12();
    let mut forward = [
        HandForceEstimator::new(model, "torso_link", "left_hand_point", EstimatorConfig::default()).unwrap(),
        HandForceEstimator::new(model, "torso_link", "right_hand_point", EstimatorConfig::default()).unwrap(),
    ];
    let mut rng = StdRng::seed_from_u64(7);
    let (mut worst_n, mut cases, mut flagged) = (0.0f64, 0, 0);
    let mut min_sigma = f64::INFINITY;
    for preset in tables.presets.iter().filter(|p| p.id.starts_with('C')) {
        for trial in 0..100 {
            let mut q = tables.pose_with_upper_body(&preset.q_ub);
            if trial > 0 {
                for &i in &tables.groups.upper_body {
                    let l = &model.joints[i].limits;
                    q[i] = (q[i] + rng.random_range(-0.25..0.25)).clamp(l.lower_rad, l.upper_rad);
                }
            }
            let torso_tilt =
                UnitQuaternion::from_euler_angles(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3), 0.0);
            let g_torso = gravity_in_frame(&torso_tilt, &GRAVITY);
            let forces = [random_force(&mut rng, 60.0), random_force(&mut rng, 60.0)];
            let mut tau = vec![0.0; model.nq()];
            for (hand, force) in forward.iter_mut().zip(&forces) {
                let chain = hand.chain().clone();
                let mut q_arm = vec![0.0; chain.len()];
                chain.gather(&q, &mut q_arm);
                let torques = hand.static_torques(&q_arm, force, &g_torso);
                for (k, &j) in chain.joints.iter().enumerate() {
                    tau[j] = torques[k];
                }
            }
            let estimates = estimator.estimate(&q, &tau, &g_torso);
            for (estimate, force) in estimates.iter().zip(&forces) {
                cases += 1;
                min_sigma = min_sigma.min(estimate.sigma_min_m);
                if estimate.near_singular {
                    flagged += 1;
                    continue;
                }
                let error = (estimate.force_n - force).amax();
                worst_n = worst_n.max(error);
                assert!(error < 1e-6, "{} trial {trial}: error {error:.3e} N for {force:?}", preset.id);
            }
        }
    }
    eprintln!("round trip: {cases} hands, worst error {worst_n:.2e} N, {flagged} flagged, min sigma {min_sigma:.4} m");
    // C1-C5 and their neighbourhoods are far from the arm's singularities.
    assert_eq!(flagged, 0);
}

#[test]
fn hanging_load_reads_as_its_weight_in_the_world() {
    // 2 kg hanging from the left hand: F = (0, 0, -19.62) N in the world, whatever the tilt.
    let model = urdf::h12();
    let tables = JointTables::h12();
    let mut left = HandForceEstimator::new(model, "torso_link", "left_hand_point", EstimatorConfig::default()).unwrap();
    let load_world = Vector3::new(0.0, 0.0, -2.0 * 9.81);
    let q = tables.pose_with_upper_body(&tables.preset("C1").unwrap().q_ub);
    let mut q_arm = vec![0.0; 7];
    left.chain().gather(&q, &mut q_arm);
    let torso = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.7);
    let g_torso = gravity_in_frame(&torso, &GRAVITY);
    let tau = left.static_torques(&q_arm, &(torso.inverse() * load_world), &g_torso);
    let estimate = left.estimate(&q_arm, &tau, &g_torso);
    assert!((torso * estimate.force_n - load_world).norm() < 1e-9);
    // And with no load the motors hold just gravity: the estimate is zero.
    let tau0 = left.static_torques(&q_arm, &Vector3::zeros(), &g_torso);
    assert!(left.estimate(&q_arm, &tau0, &g_torso).force_n.norm() < 1e-9);
}

/// A three-joint arm (yaw, pitch, elbow pitch) is singular when the elbow is straight: the hand
/// cannot move along the arm, so J J^T loses rank and the flag must rise.
#[test]
fn near_singular_poses_are_flagged_and_damped() {
    let arm = r#"<robot name="arm">
      <link name="torso"><inertial><mass value="5"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <link name="l1"><inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
      <link name="l2"><inertial><origin xyz="0.15 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
      <link name="l3"><inertial><origin xyz="0.15 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>
      <link name="hand"/>
      <joint name="yaw" type="revolute"><parent link="torso"/><child link="l1"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="50" velocity="10"/></joint>
      <joint name="pitch" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="50" velocity="10"/></joint>
      <joint name="elbow" type="revolute"><origin xyz="0.3 0 0"/><parent link="l2"/><child link="l3"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="50" velocity="10"/></joint>
      <joint name="hand_joint" type="fixed"><origin xyz="0.3 0 0"/><parent link="l3"/><child link="hand"/></joint>
    </robot>"#;
    let model = urdf::from_urdf_str(arm, &Default::default()).unwrap();
    let mut estimator = HandForceEstimator::new(&model, "torso", "hand", EstimatorConfig::default()).unwrap();
    let force = Vector3::new(0.0, 5.0, -10.0);

    let bent = [0.3, 0.4, 1.2];
    let tau = estimator.static_torques(&bent, &force, &GRAVITY);
    let estimate = estimator.estimate(&bent, &tau, &GRAVITY);
    assert!(!estimate.near_singular && estimate.damping_m2 == 0.0);
    assert!((estimate.force_n - force).norm() < 1e-9);
    assert!(estimate.inverse_condition > 0.1);

    let straight = [0.3, 0.4, 1e-4];
    let tau = estimator.static_torques(&straight, &force, &GRAVITY);
    let noisy: Vec<f64> = tau.iter().map(|t| t + 0.05).collect();
    let estimate = estimator.estimate(&straight, &noisy, &GRAVITY);
    assert!(estimate.near_singular, "{estimate:?}");
    assert!(estimate.sigma_min_m < 1e-3 && estimate.inverse_condition < 0.01);
    assert!(estimate.damping_m2 > 0.0);
    // Damping keeps 0.05 N m of torque noise from exploding along the arm (undamped it would
    // be divided by sigma_min ~ 3e-5 m: over 1000 N).
    assert!(estimate.force_n.norm() < 60.0, "{:?}", estimate.force_n);
}
