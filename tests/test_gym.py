"""The Gymnasium environment (auvform_mj.gym): API conformance, definitions, determinism, rendering.

Episodes are 2 s of paper case 1 (or 0.2 s where one step is enough); the
agent acts every 10 physics steps (100 Hz) unless a test says otherwise.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import auvform_mj as af  # noqa: E402
from auvform_mj.core.primitives import wrap_angle  # noqa: E402
from auvform_mj.gym import DEFAULT_CONTACT_PENALTY, DEFAULT_W, ENV_ID, OBS_HIGH, FormationFollowerEnv  # noqa: E402

SHORT = {"scenario.duration": 2.0}


def make(**kw) -> FormationFollowerEnv:
    kw.setdefault("overrides", SHORT)
    kw.setdefault("control_every", 10)
    return FormationFollowerEnv(**kw)


def rollout(env, seed: int, actions: np.ndarray) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, _, terminated, truncated, _ = env.step(a)
        out.append(obs)
        if terminated or truncated:
            break
    return np.array(out)


def test_registered_and_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(ENV_ID, overrides={"scenario.duration": 0.2}, control_every=10, width=64, height=48)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning at all: the observation Box is bounded (OBS_HIGH)
        check_env(env.unwrapped)  # the raw env (check_env's advice); it has the spec, so rgb_array is checked too
    env.close()
    assert isinstance(env.unwrapped, FormationFollowerEnv)


def test_module_colon_id_imports_the_module():
    env = gymnasium.make("auvform_mj.gym:" + ENV_ID, overrides={"scenario.duration": 0.1})
    assert env.unwrapped.follower == "auv1"  # default: the first follower
    env.close()


def test_spaces_scale_and_episode_length():
    env = make()
    assert env.action_space.shape == (3,) and env.observation_space.shape == (9,)
    assert env.observation_space.dtype == np.float64
    # paper_case1 sets no thrust_limit: the default AUV model's [limits] max_thrust.
    np.testing.assert_array_equal(env.scale, [1000.0, 1000.0, 400.0])
    assert env.max_episode_steps == 200  # 2 s / (1 ms x 10)
    limited = make(overrides={**SHORT, "vehicles[1].thrust_limit": [300.0, 200.0, 50.0]}, follower="auv2")
    np.testing.assert_array_equal(limited.scale, [300.0, 200.0, 50.0])
    assert (limited.row, limited.leader) == (1, 2)
    with pytest.raises(ValueError, match="follower = 'auv3'"):
        make(follower="auv3")  # the leader
    with pytest.raises(ValueError, match="control_every"):
        make(overrides={**SHORT, "scenario.control_every": 2, "output.log_every": 10}, control_every=3)


def test_observation_and_reward_definitions_on_one_step():
    # auv1 starts exactly on its desired pose: eta_l(0) = (0, 0, 2.5) plus the offset (-4, 3).
    over = {**SHORT, "vehicles[0].eta0": [-4.0, 3.0, 2.5], "output.log_every": 10}
    env = make(overrides=over, w=0.5)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:3], 0.0)
    # Relative pose in the leader's body frame: R(2.5)^T ((-4, 3) - (0, 0)), heading difference 0.
    c, s = np.cos(2.5), np.sin(2.5)
    np.testing.assert_allclose(obs[6:8], [c * -4 + s * 3, -s * -4 + c * 3], rtol=0, atol=1e-12)
    assert obs[8] == 0.0
    obs, reward, terminated, truncated, info = env.step(np.zeros(3))
    assert not terminated and not truncated and info["t"] == pytest.approx(0.01)
    env.step(np.zeros(3))  # the loop records the state at k with physics step k: the next agent step
    run = env.episode()
    j = 1  # log_every = control_every: one sample per agent step; sample 1 is t = 0.01 s
    assert run.t[j] == pytest.approx(0.01)
    x1 = run.series["x1"][j, 0]  # true error of auv1 at the end of the first step, as recorded by the loop
    x2 = run.series["x2"][j, 0]
    np.testing.assert_array_equal(obs[:3], x1)
    np.testing.assert_array_equal(obs[3:6], x2)
    assert abs(x1).max() > 1e-6  # the fault bias and w(t) have pushed it off: the test can see a wrong sign
    # Same arithmetic up to summation order: 1e-15 relative.
    assert reward == pytest.approx(-float(np.sum(x1**2)), rel=1e-15, abs=0)
    # Recorded command of the controlled row is the agent's (zero); the delivered one is eq. (12)'s bias.
    np.testing.assert_array_equal(run.series["tau_cmd"][j, 0], 0.0)
    np.testing.assert_array_equal(run.series["tau_applied"][j, 0], [0.3, 0.4, 0.2])
    # Relative pose from the recorded poses.
    eta = run.series["eta"][j]
    d = eta[0] - eta[2]
    cl, sl = np.cos(eta[2, 2]), np.sin(eta[2, 2])
    np.testing.assert_allclose(
        obs[6:9], [cl * d[0] + sl * d[1], -sl * d[0] + cl * d[1], wrap_angle(d[2])], rtol=0, atol=1e-12
    )


def test_action_is_scaled_held_and_passes_the_faults():
    env = make(overrides={**SHORT, "output.log_every": 1})
    env.reset(seed=0)
    a = np.array([1.0, -0.5, 2.0])  # the last entry is clipped to 1
    _, reward, *_ = env.step(a)
    env.step(np.zeros(3))
    run = env.episode()
    assert run.t[10] == pytest.approx(0.01)
    x1 = run.series["x1"][10, 0]  # the state the first step ended in
    # Summation order only: 1e-15 relative.
    assert reward == pytest.approx(-(float(np.sum(x1**2)) + DEFAULT_W * (1 + 0.25 + 1)), rel=1e-15)
    tau = run.series["tau_cmd"][:, 0]
    np.testing.assert_array_equal(tau[:10], np.tile([1000.0, -500.0, 400.0], (10, 1)))  # held for 10 steps
    np.testing.assert_array_equal(tau[10:], 0.0)  # then the next action
    # eq. (12) before the first fault event: E = 1, bias (0.3, 0.4, 0.2); no thrust_limit, so no clipping.
    np.testing.assert_array_equal(run.series["tau_applied"][:10, 0], np.tile([1000.3, -499.6, 400.2], (10, 1)))


@pytest.mark.parametrize("engine", ["compiled", "python"])
def test_other_vehicles_follow_simulate_exactly(engine):
    """The agent's follower is decoupled from the rest (reference from APF offsets, no contacts),
    so the leader and auv2 under their laws are bit-identical to a plain simulate() on the same engine."""
    env = make(engine=engine)
    rng = np.random.default_rng(1)
    rollout(env, 7, rng.uniform(-1, 1, (env.max_episode_steps, 3)))
    ep = env.episode()
    ref = af.simulate(env.scenario, engine=engine)
    assert ep.scenario.scenario.seed == 7 and ep.t.shape == ref.t.shape
    for key in ("eta", "eta_dot", "x1", "u", "tau_applied", "d_hat"):
        np.testing.assert_array_equal(ep.series[key][:, 1:], ref.series[key][:, 1:], err_msg=key)
    assert not np.array_equal(ep.series["eta"][:, 0], ref.series["eta"][:, 0])


@pytest.mark.parametrize(
    "over",
    [
        {},
        {"sensors.pose_noise": [1e-5] * 3, "sensors.velocity_noise": [3e-5] * 3},
        {"scenario.duration": 0.205, "output.log_every": 3},
    ],
)
def test_the_compiled_environment_is_the_numpy_one(over):
    """The environment steps the compiled loop (engine "auto"; "compiled" would refuse a fallback), and an
    episode there is the NumPy loop's: the same observations, rewards and series, within test_compiled's
    tolerances (the same operations; NumPy's own SIMD exp/pow may differ by an ulp). With sensor noise
    (the draws ahead of each kernel call must resume after a paused step's own) and with a duration that
    is not a whole number of agent steps (a shorter last step, then the final sample)."""
    from test_compiled import assert_same_run

    from auvform_mj.sim.compiled.loop import CompiledLoop

    actions = np.random.default_rng(3).uniform(-1, 1, (400, 3))
    out = {}
    for engine in ("compiled", "python"):
        env = make(overrides={**SHORT, **over}, engine=engine)
        obs, rewards = [env.reset(seed=5)[0]], []
        for a in actions:
            o, r, terminated, truncated, _ = env.step(a)
            obs.append(o)
            rewards.append(r)
            if terminated or truncated:
                break
        assert truncated and not terminated
        assert isinstance(env.loop, CompiledLoop) == (engine == "compiled")
        out[engine] = np.array(obs), np.array(rewards), env.episode()
    (oa, ra, a), (ob, rb, b) = out["compiled"], out["python"]
    np.testing.assert_allclose(oa, ob, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ra, rb, rtol=1e-9, atol=0)
    assert_same_run(a, b)


def test_random_rollout_stays_finite_and_truncates_at_duration():
    env = make()
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for i in range(200):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 3))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward) and not terminated
        assert truncated == (i == 199)
    assert info["t"] == pytest.approx(2.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))


def test_same_seed_same_episode_and_the_seed_reaches_the_sensors():
    # Sensor noise on: the scenario's only randomness, seeded by reset(seed=...).
    over = {**SHORT, "scenario.duration": 0.5, "sensors.pose_noise": [0.01, 0.01, 0.001]}
    env = make(overrides=over)
    actions = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    a, b = rollout(env, 11, actions), rollout(make(overrides=over), 11, actions)
    np.testing.assert_array_equal(a, b)
    c = rollout(env, 12, actions)
    # The leader's law sees other noise, so the follower's pose relative to the leader differs.
    assert np.abs(c[1:, 6:] - a[1:, 6:]).max() > 1e-6
    np.testing.assert_array_equal(a, rollout(env, 11, actions))  # the same env again, same episode


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_terminates_without_being_applied(bad):
    env = make()
    obs0, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([bad, 0.0, 0.0]))
    assert terminated and not truncated
    assert info["diverged"]["vehicle"] == "auv1" and "non-finite" in info["diverged"]["message"]
    assert info["t"] == 0.0  # not applied: no physics step was taken (a clip would have given full thrust)
    np.testing.assert_array_equal(obs, obs0)
    # The documented reward: the non-finite entry counts as full thrust.
    assert reward == -(float(obs[:3] @ obs[:3]) + DEFAULT_W * 1.0)
    assert env.episode().diverged == info["diverged"]


def test_observation_is_bounded_and_leaving_the_bounds_terminates():
    env = make()
    assert env.observation_space.is_bounded() and np.all(np.isfinite(env.observation_space.high))
    np.testing.assert_array_equal(env.observation_space.high, OBS_HIGH)
    # A follower starting 1.5 km from its slot: clipped into the box, flagged, and the first step ends it.
    far = make(overrides={**SHORT, "vehicles[0].eta0": [1500.0, 3.0, 2.0]})
    obs, info = far.reset(seed=0)
    assert far.observation_space.contains(obs) and obs[0] == OBS_HIGH[0]
    assert "x1_x" in info["observation_clipped"] and "x1_y" not in info["observation_clipped"]
    obs, reward, terminated, truncated, info = far.step(np.zeros(3))
    assert terminated and not truncated and far.observation_space.contains(obs)
    assert "x1_x" in info["observation_clipped"] and "beyond its bounds" in info["diverged"]["message"]
    assert np.isfinite(reward) and reward <= -(OBS_HIGH[0] ** 2)


@pytest.mark.parametrize(
    ("kw", "name"),
    [
        ({"control_every": 1.5}, "control_every"),
        ({"control_every": 0}, "control_every"),
        ({"control_every": -10}, "control_every"),
        ({"control_every": True}, "control_every"),
        ({"control_every": "10"}, "control_every"),
        ({"w": np.nan}, "w"),
        ({"w": -0.1}, "w"),
        ({"w": np.inf}, "w"),
        ({"w": "a"}, "w"),
        ({"contact_penalty": np.nan}, "contact_penalty"),
        ({"contact_penalty": -1.0}, "contact_penalty"),
        ({"terminate_on_contact": "yes"}, "terminate_on_contact"),
        ({"width": 0}, "width"),
        ({"width": 100.5}, "width"),
        ({"height": -48}, "height"),
        ({"height": 10**6}, "height"),
        ({"action_scale": [1.0, np.nan, 1.0]}, "action_scale"),
        ({"action_scale": [1.0, 2.0]}, "action_scale"),
        ({"action_scale": [1.0, 0.0, 1.0]}, "action_scale"),
        ({"render_mode": "human"}, "render_mode"),
        ({"follower": "auv3"}, "follower"),
    ],
)
def test_bad_constructor_arguments_are_one_line_value_errors(kw, name):
    with pytest.raises(ValueError, match=rf"^{name} = ") as e:
        make(**kw)
    assert "\n" not in str(e.value)


def test_whole_float_control_every_is_accepted():
    assert make(control_every=10.0).control_every == 10


def test_driving_into_the_leader_gives_the_collision_signal():
    # auv1 starts 1 m to the leader's port (hull clearance 0.34 m) and pushes to starboard at full thrust.
    psi = 2.0
    start = [-np.sin(psi), np.cos(psi), psi]
    over = {**SHORT, "scenario.duration": 0.6, "vehicles[0].eta0": start, "vehicles[2].eta0": [0.0, 0.0, psi]}
    env = make(overrides=over)
    _, info = env.reset(seed=0)
    assert not info["contact"] and info["min_hull_clearance_m"] == pytest.approx(0.34, abs=0.01)
    push = np.array([0.0, -1.0, 0.0])
    hits = []
    for _ in range(env.max_episode_steps):
        obs, reward, terminated, truncated, info = env.step(push)
        hits.append(info["contact"])
        if info["contact"]:
            assert info["contact_with"] == ("auv3",) and info["min_hull_clearance_m"] < 0.005
            # The documented penalty, on top of the error and action terms.
            assert reward == pytest.approx(-(float(obs[:3] @ obs[:3]) + DEFAULT_W + DEFAULT_CONTACT_PENALTY), rel=1e-12)
        else:
            assert info["min_hull_clearance_m"] > -0.005
        if terminated or truncated:
            break
    assert truncated and not terminated and any(hits) and not hits[0]
    run = env.episode()
    # The loop's own record agrees: contact events between auv1 and the leader, from the first contact step on.
    first = env.control_every * env.h * hits.index(True)
    assert [c["pair"] for c in run.metrics["contacts"]] == [["auv1", "auv3"]] * len(run.metrics["contacts"])
    assert run.metrics["contacts"] and first <= run.metrics["contacts"][0]["t"] < first + env.control_every * env.h
    # The contact pushes the leader off the path simulate() gives it alone.
    ref = af.simulate(env.scenario, engine="python")
    assert np.abs(run.series["eta"][:, 2] - ref.series["eta"][:, 2]).max() > 1e-6
    # terminate_on_contact ends the episode at the first contact.
    env = make(overrides=over, terminate_on_contact=True)
    env.reset(seed=0)
    steps = [env.step(push) for _ in range(hits.index(True) + 1)]
    *_, terminated, truncated, info = steps[-1]
    assert terminated and info["contact"] and "diverged" not in info
    assert not any(s[2] for s in steps[:-1])  # not before the first contact


def test_rgb_array_frames_show_the_motion():
    env = make(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (120, 160, 3) and first.dtype == np.uint8
    assert first.std() > 5  # not a blank frame: hulls on the sea floor
    for _ in range(50):
        env.step(np.array([1.0, 0.0, 0.0]))
    later = env.render()
    assert np.abs(later.astype(int) - first.astype(int)).max() > 50  # the vehicles moved in the picture
    env.close()
    env.close()  # closing twice is allowed
    quiet = make()
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None  # no render_mode: nothing, and Gymnasium's warning says why
