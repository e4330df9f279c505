"""The grasp attempt in PyBullet (the thesis's engine), for the speed comparison only.

The same scene from primitives (tray floor plane, brick body + stud-envelope boxes, a hand on
3 prismatic + 3 revolute virtual links with two box fingers on prismatic joints), the same
timestep, durations and control references as envs/grasp_model.py: the mount joints follow
the planned pose with stiff position motors, both fingers are driven to gap / 2 with the
finger force as the motor's force limit, the hand lifts on the same minimum-jerk profile.
Success: the brick rose >= success_lift and both fingers are within contact_tol of it.
It is not the reference of the MJX rollout (plain MuJoCo is); its agreement with MuJoCo is
reported as a curiosity.  Needs ``pip install pybullet`` (the ``bench`` extra).
"""

from __future__ import annotations

import time

import numpy as np

from envs import grasp_model as gm

__all__ = ["PyBulletGrasp", "time_attempts"]


class PyBulletGrasp:
    """One PyBullet world (DIRECT mode, one core) that runs attempts one after another."""

    def __init__(self, config: gm.GraspConfig = gm.GraspConfig()):
        import pybullet as pb

        self.pb, self.config = pb, config
        self.cid = pb.connect(pb.DIRECT)
        c = self.cid
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        pb.setTimeStep(config.timestep, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=max(config.iterations, 10),
                                     physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.floor = pb.createMultiBody(0, plane, physicsClientId=c)
        pb.changeDynamics(self.floor, -1, lateralFriction=config.floor_friction,
                          physicsClientId=c)

        half = gm.BRICK_HALF_SIZE
        brick_shape = pb.createCollisionShapeArray(
            [pb.GEOM_BOX, pb.GEOM_BOX], halfExtents=[list(half), [0.0144, 0.0064, 0.00085]],
            collisionFramePositions=[[0, 0, 0], [0, 0, 0.00565]], physicsClientId=c)
        self.brick = pb.createMultiBody(0.0023, brick_shape, basePosition=gm.BRICK_CENTRE,
                                        physicsClientId=c)
        pb.changeDynamics(self.brick, -1, lateralFriction=config.pad_friction,
                          localInertiaDiagonal=[6.551e-8, 2.115e-7, 2.417e-7],
                          physicsClientId=c)

        # hand: 6 virtual links (x, y, z slides; z, y, x hinges), palm on the last, 2 fingers
        nothing = -1
        left, right = (pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.008, 0.003, 0.0225],
                                               collisionFramePosition=[0, side * 0.003, 0.0155],
                                               physicsClientId=c) for side in (1, -1))
        palm = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.02, 0.05, 0.008],
                                       collisionFramePosition=[0, 0, 0.046], physicsClientId=c)
        p, r = pb.JOINT_PRISMATIC, pb.JOINT_REVOLUTE
        masses = [0.01] * 5 + [0.2, 0.02, 0.02]
        shapes = [nothing] * 5 + [palm, left, right]
        frames = [[0, 0, 0]] * 5 + [[0, 0, 0.046], [0, 0.003, 0.0155], [0, -0.003, 0.0155]]
        parents = [0, 1, 2, 3, 4, 5, 6, 6]  # 1-based parent links, 0 = base
        types = [p, p, p, r, r, r, p, p]
        axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 1, 0], [1, 0, 0],
                [0, 1, 0], [0, -1, 0]]
        # link 5 (roll) carries the palm; the fingers hang off it
        self.hand = pb.createMultiBody(
            0, nothing, basePosition=[0, 0, 0],
            linkMasses=masses, linkCollisionShapeIndices=shapes,
            linkVisualShapeIndices=[-1] * 8, linkPositions=[[0, 0, 0]] * 8,
            linkOrientations=[[0, 0, 0, 1]] * 8, linkInertialFramePositions=frames,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * 8, linkParentIndices=parents,
            linkJointTypes=types, linkJointAxis=axes, physicsClientId=c)
        for link in range(8):
            pb.changeDynamics(self.hand, link, lateralFriction=config.pad_friction,
                              linearDamping=0, angularDamping=0, physicsClientId=c)
            pb.setCollisionFilterPair(self.hand, self.brick, link, -1, int(link >= 6),
                                      physicsClientId=c)
            pb.setCollisionFilterPair(self.hand, self.floor, link, -1, int(link >= 6),
                                      physicsClientId=c)
        self.models = gm.build_models(config)

    def attempt(self, x7: np.ndarray) -> tuple[bool, float]:
        """One attempt; returns (success, lift)."""
        pb, c, cfg = self.pb, self.cid, self.config
        x = np.asarray(x7, np.float64).reshape(1, 7)
        x, _ = gm.sanitize_actions(x, gm.GRASP7_LOW.astype(np.float64),
                                   gm.GRASP7_HIGH.astype(np.float64))
        pose, gap = gm.mount_pose(x)
        ctrl = gm.control_schedule(pose, gap, cfg, np.ones(6), np.zeros(6), np.zeros(6))[0]
        q0 = gm.start_qpos(pose, self.models.brick_qpos)[0]
        pb.resetBasePositionAndOrientation(self.brick, q0[8:11], [*q0[12:15], q0[11]],
                                           physicsClientId=c)
        pb.resetBaseVelocity(self.brick, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        for j in range(8):
            pb.resetJointState(self.hand, j, q0[j], 0.0, physicsClientId=c)
        mount = list(range(6))
        for k in range(cfg.num_steps):
            pb.setJointMotorControlArray(self.hand, mount, pb.POSITION_CONTROL,
                                         targetPositions=list(ctrl[k, :6]), forces=[500.0] * 6,
                                         positionGains=[0.5] * 6, physicsClientId=c)
            pb.setJointMotorControlArray(self.hand, [6, 7], pb.POSITION_CONTROL,
                                         targetPositions=[ctrl[k, 6] / 2] * 2,
                                         forces=[cfg.finger_force] * 2, physicsClientId=c)
            pb.stepSimulation(physicsClientId=c)
        lift = pb.getBasePositionAndOrientation(self.brick, physicsClientId=c)[0][2] - \
            self.models.brick_qpos[2]
        touch = [len(pb.getClosestPoints(self.hand, self.brick, cfg.contact_tol, link, -1,
                                         physicsClientId=c)) > 0 for link in (6, 7)]
        return bool(lift >= cfg.success_lift and all(touch)), float(lift)

    def close(self):
        self.pb.disconnect(self.cid)


def time_attempts(x: np.ndarray, config: gm.GraspConfig = gm.GraspConfig()) -> dict:
    """Run the attempts x (N, 7) one after another; attempts/s on one core and outcomes."""
    sim = PyBulletGrasp(config)
    try:
        start = time.perf_counter()
        out = [sim.attempt(xi) for xi in x]
        seconds = time.perf_counter() - start
    finally:
        sim.close()
    success = np.array([o[0] for o in out])
    return {"attempts_s": len(x) / seconds, "success": success,
            "success_rate": float(success.mean()), "lift": np.array([o[1] for o in out])}
