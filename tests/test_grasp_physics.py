"""Properties of the default grasp physics, in plain MuJoCo on the CPU (seconds).

On a small fixed set of near-brick attempts that start free (32 of benchmarks/grasp_physics.py's
"bench" distribution, 32 of its "grasp3" one): held bricks stay out of the pads, the verdicts
survive a quarter of the timestep, and models/grasp_scene.xml is the model that runs. The
earlier soft-contact default (preset soft40 of benchmarks/grasp_sim.py) fails the first two
on this set (held median 1.32 mm, 23 of 64 attempts deeper than 3 mm, deepest 6.8 mm; 55 of
64 verdicts kept), the default passes them (0.95 mm, p99 2.5 mm, none deeper than 3 mm,
deepest 2.7 mm; 62 of 64; the elliptic stiff_elliptic_nostuds_ls2: 0.58 mm, p99 0.8 mm, 1,
3.0 mm; 62 of 64).
"""

import dataclasses

import mujoco
import numpy as np
import pytest

from envs import grasp_model as gm
from envs import grasp_physics as gp
from envs.grasp_reference import ReferenceRunner


@pytest.fixture(scope="module")
def attempts():
    """(actions (64, 7), outcomes, qpos of every step) of the default config."""
    with ReferenceRunner(gm.GraspConfig()) as runner:
        x = np.concatenate([gp.free_actions(runner, "bench", 32, 7),
                            gp.free_actions(runner, "grasp3", 32, 8)])
        outcomes, qpos = gp.trajectories(runner, x)
        pen = gp.pad_penetration(qpos, runner)
    return x, outcomes, qpos, pen


def test_held_bricks_stay_out_of_the_pads(attempts):
    _, (_, success, _), _, pen = attempts
    assert pen["held_attempts"] >= 30 and success.mean() > 0.4  # the set holds many grasps
    assert pen["pen_held_median_mm"] <= 1.0
    assert pen["pen_held_p99_mm"] < gp.HALF_FINGER * 1e3
    # no pad passes through the brick's face or the brick through the 6 mm finger; a kicked
    # brick can meet a closing pad 3-4 mm deep (none of these 64; 0-0.5% of the benchmark's
    # sets of 2,000)
    assert pen["pen_max_mm"] < 2 * gp.HALF_FINGER * 1e3
    assert pen["pen_over_half_finger"] <= 2


def test_verdicts_survive_a_quarter_timestep(attempts):
    x, (_, success, _), _, _ = attempts
    fine = gp.fine_config(gm.GraspConfig())
    assert fine.num_steps == 4 * gm.GraspConfig().num_steps
    with ReferenceRunner(fine) as runner:
        _, success_fine, _ = runner(x)
    assert np.mean(success == success_fine) >= 0.95


def test_penetration_measure_sees_a_pad_inside_the_brick():
    """pad_penetration on hand-made states: a pad 2 mm inside the brick's side, lifted."""
    with ReferenceRunner(gm.GraspConfig(), 1) as runner:
        x = np.array([[0.6, 0.0, 0.06, 0.0, 0.0, 0.0, 0.0]], np.float64)
        qpos = gm.start_qpos(gm.mount_pose(x)[0], runner.models.brick_qpos)
        qpos[:, 10] += 0.06 - gm.BRICK_CENTRE[2]  # brick centred between the pads, lifted
        qpos[:, 6:8] = gm.BRICK_HALF_SIZE[1] - np.array([0.002, 0.0005])  # left 2, right 0.5 mm
        pen = gp.pad_penetration(qpos[:, None, :], runner)
    assert pen["held_attempts"] == 1
    assert abs(pen["pen_max_mm"] - 2.0) < 1e-6
    assert abs(pen["pen_held_median_mm"] - 1.25) < 1e-6  # median of the two pads


def test_scene_file_is_the_default_model():
    """models/grasp_scene.xml compiles to the model GraspConfig() runs (the mount gains to the
    4 digits the file writes)."""
    sim = gm.build_models(gm.GraspConfig()).sim
    spec = mujoco.MjModel.from_xml_path(gm.SCENE_XML)
    for name in ("timestep", "integrator", "cone", "solver", "iterations", "ls_iterations",
                 "disableflags", "tolerance"):
        assert getattr(sim.opt, name) == getattr(spec.opt, name), name
    for name in ("pair_dim", "pair_geom1", "pair_geom2", "pair_solref", "pair_solimp",
                 "pair_friction", "pair_margin", "actuator_forcerange", "dof_armature"):
        np.testing.assert_array_equal(getattr(sim, name), getattr(spec, name), err_msg=name)
    for name in ("actuator_gainprm", "actuator_biasprm", "dof_damping"):
        np.testing.assert_allclose(getattr(sim, name), getattr(spec, name), rtol=5e-4,
                                   err_msg=name)


def test_stud_pairs_are_an_option():
    """use_stud_pairs adds the two finger-stud pairs with the settings of the other pads."""
    studs = gm.build_models(dataclasses.replace(gm.GraspConfig(), use_stud_pairs=True)).sim
    plain = gm.build_models(gm.GraspConfig()).sim
    assert studs.npair == plain.npair + 2
    i = studs.pair("left_studs").id
    np.testing.assert_array_equal(studs.pair_solimp[i], plain.pair_solimp[plain.pair("left_brick").id])
    np.testing.assert_array_equal(studs.pair_friction[i],
                                  plain.pair_friction[plain.pair("left_brick").id])


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="divide"):
        gp.fine_config(gm.GraspConfig(), 0)
    with ReferenceRunner(gm.GraspConfig(), 1) as runner:
        with pytest.raises(ValueError, match="nowhere"):
            gp.free_actions(runner, "nowhere", 4, 0)


def _preset(name: str) -> gm.GraspConfig:
    """The GraspConfig of one of benchmarks/grasp_sim.py's PRESETS."""
    from benchmarks.grasp_sim import PRESETS

    return dataclasses.replace(gm.GraspConfig(), **PRESETS[name])


#: Attempts of the benchmark (benchmarks/grasp_physics.py, 500 per distribution, the i-th
#: drawn with seed + i) in which stiff_elliptic_nostuds_ls2's pads (elliptic cones, the
#: (8 ms, 1) contacts, pad friction 1.0) go deeper than half a finger, by seed:
#: the benchmark's own sets (seed 100) and an independent draw (seed 200). Mostly both pads
#: meeting a centred brick that turns into them at the end of the closing.
_DEEP_UNDER_DEFAULT = {100: {"bench": (103, 153), "upright": (320,), "grasp3": (202, 384, 424)},
                       200: {"bench": (185,), "upright": (417,), "grasp3": (11, 26, 98, 338, 480)}}


def test_firm_pads_keep_the_benchmarks_deepest_impacts_within_half_a_finger():
    """Preset firm_pads_mu15 (pad friction 1.5, contact spring 3/4 of the (8 ms, 1) one's) on
    the 13 attempts where stiff_elliptic_nostuds_ls2 goes 3.1-6.6 mm deep: none deeper than
    3 mm, and it lifts the brick at least as often; stiff_elliptic_nostuds_ls2 on the same
    attempts is the control."""
    firm = _preset("firm_pads_mu15")
    assert firm.contact_stiffness == 11719.0 and firm.pad_friction == 1.5
    assert firm.cone == "elliptic" and firm.finger_condim_floor == 3
    with ReferenceRunner(_preset("stiff_elliptic_nostuds_ls2")) as runner:
        x = np.concatenate([gp.free_actions(runner, dist, 500, seed=seed + i)[list(rows)]
                            for seed, picked in _DEEP_UNDER_DEFAULT.items()
                            for i, dist in enumerate(gp.DISTRIBUTIONS)
                            for rows in [picked.get(dist, ())] if rows])
        (_, success_default, _), qpos = gp.trajectories(runner, x)
        default = gp.pad_penetration(qpos, runner)
    assert len(x) == 13 and default["pen_over_half_finger"] >= 10
    with ReferenceRunner(firm) as runner:
        (_, success, _), qpos = gp.trajectories(runner, x)
        pen = gp.pad_penetration(qpos, runner)
    assert success.sum() >= success_default.sum() >= 11
    assert pen["pen_over_half_finger"] == 0 and pen["pen_max_mm"] < gp.HALF_FINGER * 1e3
    assert pen["pen_held_median_mm"] <= 1.0


def test_direct_solref_and_full_solimp_reach_the_model():
    """contact_stiffness / contact_damping write MuJoCo's direct solref (-k, -b) (the default's
    (-11719, -250)); the time-constant form (8 ms, 1) is the same reference spring as
    (-15625, -250) (k = 1 / tc^2, b = 2 / tc before MuJoCo's division by dmax), so the two give
    the same outcomes; a 5-entry solimp is written as given."""
    np.testing.assert_allclose(gm.build_models(gm.GraspConfig()).sim.pair_solref,
                               [[-11719.0, -250.0]] * 5)
    direct = dataclasses.replace(gm.GraspConfig(), contact_stiffness=1 / 0.008 ** 2,
                                 contact_damping=2 / 0.008,
                                 contact_solimp=(0.95, 0.99, 0.001, 0.4, 3.0))
    sim = gm.build_models(direct).sim
    np.testing.assert_allclose(sim.pair_solref, [[-15625.0, -250.0]] * sim.npair)
    np.testing.assert_allclose(sim.pair_solimp, [[0.95, 0.99, 0.001, 0.4, 3.0]] * sim.npair)
    same = dataclasses.replace(direct, contact_solimp=(0.95, 0.99, 0.001))
    timeconst = dataclasses.replace(gm.GraspConfig(), contact_stiffness=0.0, contact_damping=0.0)
    np.testing.assert_allclose(gm.build_models(timeconst).sim.pair_solref, [[0.008, 1.0]] * 5)
    x = np.array([[0.6, 0.0, 0.009, 0.0, 0.0, 0.0, 0.005],
                  [0.6, 0.003, 0.009, 0.0, 0.0, 0.3, 0.005]], np.float32)
    with ReferenceRunner(timeconst, 1) as a, ReferenceRunner(same, 1) as b:
        (_, s_a, i_a), q_a = gp.trajectories(a, x)
        (_, s_b, i_b), q_b = gp.trajectories(b, x)
    np.testing.assert_array_equal(s_a, s_b)
    np.testing.assert_allclose(q_a, q_b, atol=1e-9)
    with pytest.raises(ValueError, match="contact_stiffness"):
        gm.GraspConfig(contact_stiffness=-1.0)
    with pytest.raises(ValueError, match="contact_solimp"):
        gm.GraspConfig(contact_solimp=(0.95, 0.99, 0.001, 1.5, 2.0))


def test_finger_profile_plans_the_gripper_set_point():
    """finger_profile (v_0, q_1, v_1): the set point is twice the planned pad distance,
    0.04 - v_0 t, then q_1 - v_1 (t - t_1), never below the gap; () keeps the gap."""
    cfg = dataclasses.replace(gm.GraspConfig(), finger_profile=(0.4, 0.02, 0.1),
                              finger_damping=4.0)
    m = gm.build_models(cfg)
    pose = np.zeros((1, 6))
    grip = gm.control_schedule(pose, np.array([0.005]), cfg, m.kp, m.kv, m.mount_mass)[0, :, 6]
    t = (np.arange(cfg.num_steps) + 1) * cfg.timestep
    q = np.where(t < 0.05, 0.04 - 0.4 * t, 0.02 - 0.1 * (t - 0.05))
    np.testing.assert_allclose(grip, np.maximum(0.005, 2 * q), atol=1e-12)
    # the MJX rollout's path: jax.numpy under jit, float32
    import jax
    import jax.numpy as jnp

    traced = jax.jit(lambda p, g: gm.control_schedule(p, g, cfg, m.kp, m.kv, m.mount_mass,
                                                      xp=jnp))
    out = np.asarray(traced(jnp.zeros((1, 6), jnp.float32), jnp.array([0.005], jnp.float32)))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0, :, 6], grip, atol=1e-6)
    plain = gm.control_schedule(pose, np.array([0.005]), gm.GraspConfig(), m.kp, m.kv,
                                m.mount_mass)[0, :, 6]
    np.testing.assert_array_equal(plain, 0.005)
    for bad in [(0.4, 0.02), (0.4, 0.05, 0.1), (0.4, 0.02, -0.1), (0.4, 0.02, 0.1, 0.03, 0.1)]:
        with pytest.raises(ValueError, match="finger_profile"):
            gm.GraspConfig(finger_profile=bad)


@pytest.mark.parametrize("flag, message", [
    ("--candidate=x", "--candidate takes NAME={JSON object of GraspConfig fields}, got 'x'"),
    ('--candidate=a={"pad_friction": -1}',
     "--candidate a: GraspConfig.pad_friction must be a positive number, got -1"),
    ("--candidate=default={}", "--candidate names ['default'] are presets of --presets"),
])
def test_benchmark_candidate_flag_errors_are_one_line(flag, message, capsys):
    from benchmarks import grasp_physics as bench

    with pytest.raises(SystemExit) as exit_:
        bench.main([flag])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith("error: " + message)


def test_presets_write_out_the_default_and_the_one_before_it():
    """benchmarks/grasp_sim.py's presets name every field they measured: firm_pyramidal_lean is
    GraspConfig(), stiff_elliptic_nostuds_ls2 the elliptic (8 ms, 1) physics it replaced."""
    default = gm.GraspConfig()
    assert _preset("firm_pyramidal_lean") == default
    before = gm.build_models(_preset("stiff_elliptic_nostuds_ls2")).sim
    now = gm.build_models(default).sim
    assert before.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert now.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    np.testing.assert_allclose(before.pair_solref, [[0.008, 1.0]] * 5)
    pads = [before.pair(name).id for name in ("left_brick", "right_brick")]
    np.testing.assert_array_equal(before.pair_friction[pads, 0], 1.0)
    np.testing.assert_array_equal(now.pair_friction[pads, 0], 1.5)
    floor = [before.pair(name).id for name in ("left_floor", "right_floor")]
    np.testing.assert_array_equal(before.pair_dim[floor], 3)
    np.testing.assert_array_equal(now.pair_dim[floor], 1)
