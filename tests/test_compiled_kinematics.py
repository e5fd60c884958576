"""The compiled kinematics and dynamics of the arm and tool (issue 14) against Drake's,
on the arm model the impedance loop uses: TCP pose, Jacobian, gravity torques and the
arm's mass matrix over the joint ranges, fingers anywhere in their stroke."""

import numpy as np
import pytest

from forcerft_drake.stations import compiled_kinematics as ck
from forcerft_drake.stations.kinematics import X_GRIPPER_TCP, ArmModel


@pytest.fixture(scope="module")
def model():
    model = ArmModel()
    return model, ck.Tree.from_plant(model.plant)


def test_the_tree_is_the_plant_s(model):
    arm, tree = model
    assert tree.names[0] == "world" and len(tree.names) == arm.plant.num_bodies()
    assert list(tree.coordinate[tree.kind == ck.REVOLUTE]) == list(range(7))
    assert (tree.ancestor[tree.body("gripper_base")] == 1).all()  # every joint moves it
    assert (tree.ancestor[tree.body("fr3_link3")] == [1, 1, 1, 0, 0, 0, 0]).all()
    np.testing.assert_allclose(tree.reflected, [1e-1] * 4 + [5e-2] * 3)  # rotor x 100^2


def test_pose_jacobian_gravity_and_mass_matrix_are_drake_s(model):
    arm, tree = model
    rng = np.random.default_rng(14)
    gripper = tree.body("gripper_base")
    for _ in range(40):
        q = rng.uniform(arm.arm_q_lower, arm.arm_q_upper)
        fingers = rng.uniform(0.0, 0.0425, 2)
        arm.set(q, fingers)
        X, axes, origins = ck.forward(np.concatenate([q, fingers]), *tree.arrays())
        X_tcp = X[gripper] @ X_GRIPPER_TCP.GetAsMatrix4()
        np.testing.assert_allclose(X_tcp, arm.tcp_pose().GetAsMatrix4(), rtol=0, atol=1e-14)
        J = ck.point_jacobian(X, axes, origins, tree.kind, tree.coordinate, tree.ancestor,
                              gripper, X_tcp[:3, 3].copy(), 7)
        np.testing.assert_allclose(J, arm.tcp_jacobian(), rtol=0, atol=1e-14)
        g = ck.gravity_torque(X, axes, origins, tree.kind, tree.coordinate, tree.ancestor,
                              tree.mass, tree.com, tree.gravity, 7)
        np.testing.assert_allclose(g, arm.gravity_torque(), rtol=0, atol=1e-12)
        M = ck.mass_matrix(X, axes, origins, tree.kind, tree.coordinate, tree.ancestor,
                           tree.mass, tree.com, tree.inertia, tree.reflected, 7)
        np.testing.assert_allclose(M, arm.mass_matrix(), rtol=0, atol=1e-13)


def test_an_unsupported_joint_is_a_clear_error():
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import BallRpyJoint, SpatialInertia

    plant = MultibodyPlant(0.0)
    body = plant.AddRigidBody("ball", SpatialInertia.SolidSphereWithMass(1.0, 0.1))
    plant.AddJoint(BallRpyJoint("socket", plant.world_frame(), body.body_frame(), 0.0))
    plant.Finalize()
    with pytest.raises(ValueError, match="socket: ball_rpy joints are not supported"):
        ck.Tree.from_plant(plant, arm_coordinates=0)
