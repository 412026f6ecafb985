"""Several scenes in one learner (Sec. V-C): branch routing, the multi-scene environment, MgCl and InvDM
within a scene, resume, identity and names, the Fig. 7 grid and C6, and learning on two tiny rooms."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from mgvn.a3c import A3CConfig, Learner, NetworkPolicy, SharedRMSprop, load_checkpoint, observation_tensor, train
from mgvn.envs import MultiSceneNavigation, SceneSet, resolve_goals
from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_frames
from mgvn.experiments import (FIG7_BASELINE_FRAMES, FIG7_BASELINES, FIG7_FRAMES, FIG7_SCENES, RESULTS_DIR,
                              fig7_curves, fig7_grid, fig7_method_curves, fig7_method_scores, load_results,
                              plateau_frame, run_name, size_fig7_baseline_frames, size_fig7_frames)
from mgvn.invdm import invdm_batch
from mgvn.nets import BranchedLinear, MultigoalNet
from mgvn.runner import identity_hash, run_identity, stored_identity
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room


@pytest.fixture(scope="module")
def rooms():
    """Two tiny rooms of different sizes: 32 and 36 states."""
    return [build_graph(small_room(4, 2, 0)), build_graph(small_room(3, 3, 1))]


@pytest.fixture(scope="module")
def scene_set(rooms):
    return SceneSet(rooms)


def _cfg(rooms, **kw):
    base = dict(scenes=tuple(r.name for r in rooms), num_goals=2, method="invdm+mgcl", num_workers=1,
                envs_per_worker=4, total_frames=200, checkpoint_every=100, seed=2, multibranch=True,
                threads_per_worker=1)
    return A3CConfig(**{**base, **kw})


# ------------------------------------------------------------------ branches

def test_a_branched_layer_sends_each_sample_through_its_scenes_matrix():
    torch.manual_seed(0)
    layer = BranchedLinear(3, 5, 4)
    x, scene = torch.randn(2, 4, 5), torch.tensor([[2, 0, 2, 1], [1, 1, 0, 2]])
    want = torch.einsum("tbi,tbio->tbo", x, layer.weight[scene]) + layer.bias[scene]
    torch.testing.assert_close(layer(x, scene), want)
    torch.testing.assert_close(layer(x[0], 1), x[0] @ layer.weight[1] + layer.bias[1])
    with pytest.raises(ValueError, match="one index per sample"):
        layer(x, torch.tensor([0, 1]))
    with pytest.raises(IndexError, match="branches"):
        layer(x, 3)


def test_a_samples_gradient_reaches_only_its_scenes_branch_and_the_shared_layers():
    torch.manual_seed(0)
    net = MultigoalNet(branches=3)
    obs, goal, nxt = (torch.randint(0, 256, (4, 84, 84, 3), dtype=torch.uint8) for _ in range(3))
    scene = torch.tensor([2, 0, 1, 2])
    route = net.route(scene)  # the goal and the next view of each sample are in its scene too
    f, f_goal, f_next = (net.encoder(x, route) for x in (obs, goal, nxt))
    h, _ = net.recur(f, net.initial_state(4))
    logits, value = net.heads(net.h_a(f, f_goal, route), h, route)
    invdm = net.invdm_logits(f, f_next, route)
    branched = {n: p for n, p in net.named_parameters()
                if isinstance(net.get_submodule(n.rsplit(".", 1)[0]), BranchedLinear)}
    assert {n.rsplit(".", 1)[0] for n in branched} == {"encoder.fc", "fc_a", "action_predictor.0", "action_predictor.2",
                                                       "policy", "value"}
    shared = {n: p for n, p in net.named_parameters() if n not in branched}
    assert {n.split(".")[0] for n in shared} == {"encoder", "lstm"}  # the convolutions and the LSTM
    # sample 1 (scene 0) and sample 2 (scene 1): their A3C outputs, and the InvDM's output of sample 2
    for out, i, own in ((logits[1].sum() + value[1], 1, 0), (invdm[2].sum(), 2, 1)):
        names = list(branched)
        grads = torch.autograd.grad(out, [branched[n] for n in names], retain_graph=True, allow_unused=True)
        for n, g in zip(names, grads):
            if g is None:  # e.g. the InvDM head does not take part in the policy
                continue
            other = [k for k in range(3) if k != own]
            assert float(g[other].abs().sum()) == 0.0, f"sample {i}'s gradient reaches another scene's {n}"
        assert any(g is not None and float(g[own].abs().sum()) > 0 for g in grads)
        conv = torch.autograd.grad(out, [net.encoder.conv1.weight], retain_graph=True)[0]
        assert float(conv.abs().sum()) > 0  # the shared convolutions learn from every scene


def test_one_branch_is_the_paper_s_network_unchanged():
    torch.manual_seed(0)
    one = MultigoalNet()
    torch.manual_seed(0)
    also = MultigoalNet(branches=1)
    assert not any(isinstance(m, BranchedLinear) for m in one.modules())
    for (n, a), (m, b) in zip(one.named_parameters(), also.named_parameters()):
        assert n == m and torch.equal(a, b)
    assert set(MultigoalNet(branches=2).state_dict()) == set(one.state_dict())  # same names, stacked shapes
    groups = MultigoalNet(branches=2).clip_groups()
    assert sum(p.numel() for g in groups.values() for p in g) == sum(p.numel() for p in MultigoalNet(branches=2).parameters())


def test_branched_layers_are_initialised_like_their_one_branch_counterparts():
    net = MultigoalNet(branches=3)
    w = net.encoder.fc.weight  # (3, 2592, 256): each branch's (256, 2592) matrix orthogonal, gain sqrt(2)
    for k in range(3):
        m = w[k].T
        torch.testing.assert_close(m @ m.T, 2.0 * torch.eye(256), atol=1e-3, rtol=0)
    assert not torch.equal(w[0], w[1])
    assert float(net.policy.weight.abs().max()) < 0.05  # gain 0.01: a near-uniform first policy in every scene
    assert float(net.value.bias.abs().sum()) == 0.0


def test_a_multibranch_policy_needs_the_scene_it_acts_in(rooms):
    net = MultigoalNet(branches=2)
    with pytest.raises(ValueError, match="branch="):
        NetworkPolicy(net, rooms[0])
    p = NetworkPolicy(net, rooms[1], branch=1)
    goals = rooms[1].choose_goals(2)
    a = p.act(np.array([0, 1]), goals, np.random.default_rng(0))
    assert a.shape == (2,) and set(a.tolist()) <= {0, 1, 2}


# ------------------------------------------------------------------ the environment

def test_a_scene_set_has_one_table_with_global_ids_that_never_leave_their_scene(rooms, scene_set):
    assert scene_set.num_states == sum(r.num_states for r in rooms) and scene_set.name == "Small-0+Small-1"
    assert np.array_equal(scene_set.observations[rooms[0].num_states + 5], rooms[1].observations[5])
    where, local = scene_set.local_ids(np.arange(scene_set.num_states))
    assert np.array_equal(scene_set.scene_of_state[scene_set.transitions], np.repeat(where[:, None], 3, 1))
    assert np.array_equal(scene_set.transitions[rooms[0].num_states + 7] - rooms[0].num_states, rooms[1].transitions[7])
    with pytest.raises(ValueError, match="distinct names"):
        SceneSet([rooms[0], rooms[0]])


def test_every_environment_stays_in_its_scene_and_cycles_through_its_scenes_goals(rooms, scene_set):
    goals = [rooms[0].choose_goals(2, 0), rooms[1].choose_goals(3, 0)]
    env = MultiSceneNavigation(scene_set, goals, 5, seed=1, max_episode_steps=200, env_offset=0)
    assert env.scene_of_env.tolist() == [0, 1, 0, 1, 0]
    shortest = ShortestPathPolicy(SceneSetView(scene_set))
    rng = np.random.default_rng(0)
    seen = [[int(env.goal_index[b])] for b in range(5)]
    for _ in range(400):
        assert (scene_set.scene_of_state[env.state] == env.scene_of_env).all()
        assert (env.goal_scene[env.goal_index] == env.scene_of_env).all()
        assert (env.state != env.goal).all()
        step = env.step(shortest.act(env.state, env.goal, rng))
        for b in np.flatnonzero(step.terminated):
            seen[b].append(int(env.goal_index[b]))
    for b in range(5):
        first, count = env.goal_first[env.scene_of_env[b]], env.goal_count[env.scene_of_env[b]]
        local = np.array(seen[b]) - first
        assert len(local) > count and ((local[1:] - local[:-1]) % count == 1).all(), f"env {b}: goals {seen[b]}"


class SceneSetView:
    """The oracle's view of a SceneSet: global transitions, and distances that are -1 across scenes."""

    def __init__(self, scene_set):
        n = scene_set.num_states
        d = np.full((n, n), -1, dtype=np.int64)
        for s, sc in enumerate(scene_set.scenes):
            o = scene_set.offsets[s]
            d[o:o + sc.num_states, o:o + sc.num_states] = sc.distances
        self.transitions, self.distances = scene_set.transitions, d


def test_two_environments_with_one_seed_step_alike_and_the_split_balances_scenes_over_learners(rooms, scene_set):
    goals = [rooms[0].choose_goals(2), rooms[1].choose_goals(2)]
    a, b = (MultiSceneNavigation(scene_set, goals, 3, seed=4) for _ in range(2))
    rng = np.random.default_rng(3)
    for _ in range(50):
        act = rng.integers(0, 3, 3)
        sa, sb = a.step(act), b.step(act)
        assert all(np.array_equal(x, y) for x, y in zip(sa, sb))
    # two learners of 3 environments on 2 scenes: 3 environments per scene in all
    r0, r1 = (MultiSceneNavigation(scene_set, goals, 3, seed=0, env_offset=r * 3) for r in (0, 1))
    assert np.bincount(np.concatenate([r0.scene_of_env, r1.scene_of_env])).tolist() == [3, 3]
    with pytest.raises(ValueError, match="goals of each"):
        MultiSceneNavigation(scene_set, goals[:1], 3)
    with pytest.raises(ValueError, match="not goal candidates"):
        MultiSceneNavigation(scene_set, [goals[0], [10 ** 6]], 3)


# ------------------------------------------------------------------ the learner

def _learner(cfg, rooms):
    from mgvn.a3c import _prepare, make_optimizers

    scene_set, goals = _prepare(cfg, rooms)
    torch.manual_seed(0)
    net = MultigoalNet(branches=cfg.num_branches)
    params = list(net.parameters())
    opt, invdm_opt = make_optimizers(cfg, params, SharedRMSprop.make_state(params), SharedRMSprop.make_state(params))
    return Learner(cfg, 0, scene_set, observation_tensor(scene_set), goals, net, opt, invdm_optimizer=invdm_opt)


def test_mgcl_relabels_only_with_goals_of_the_environments_own_scene(rooms):
    learner = _learner(_cfg(rooms, envs_per_worker=2), rooms)
    goals, goal_scene = learner.goals, learner.goal_scene.numpy()
    r = learner.act()
    T = r.actions.shape[0]
    g0, g1 = goals[goal_scene == 0], goals[goal_scene == 1]  # env 0 is in scene 0, env 1 in scene 1
    reached = r.reached.copy()
    reached[1, 0], reached[3, 0] = g1[0], g0[1]  # env 0 "reaches" a goal of the other scene, then one of its own
    reached[2, 1] = g0[0]
    slots = torch.tensor([[int(np.flatnonzero(goals == g0[0])[0]), int(np.flatnonzero(goals == g1[1])[0])]] * T)
    dones = torch.zeros(T, 2, dtype=torch.bool)
    steps, envs, goal_slots, _ = learner.relabel(r._replace(reached=reached, goal_slots=slots, dones=dones))
    pairs = set(zip(envs.tolist(), goals[goal_slots.numpy()].tolist()))
    assert (0, int(g0[1])) in pairs  # its own scene's other goal is relabelled
    assert all(goal_scene[np.flatnonzero(goals == g)[0]] == learner.env.scene_of_env[e] for e, g in pairs)


def test_invdm_pairs_are_consecutive_views_of_one_environment_and_never_cross_scenes(rooms, scene_set):
    learner = _learner(_cfg(rooms, envs_per_worker=4), rooms)
    prev = None
    for _ in range(30):
        r = learner.act()
        feats = r.states.unsqueeze(-1).double()  # the state ids stand in for the features
        before, after, labels, valid = invdm_batch(feats, r.actions, r.dones, prev[0] if prev else None,
                                                   *(prev[1:] if prev else (torch.zeros(4, dtype=torch.long),
                                                                            torch.ones(4, dtype=torch.bool))))
        b, a = before[valid].squeeze(-1).long().numpy(), after[valid].squeeze(-1).long().numpy()
        assert (scene_set.scene_of_state[b] == scene_set.scene_of_state[a]).all()
        assert np.array_equal(scene_set.transitions[b, labels[valid].numpy()], a)  # the action led there
        prev = (feats[-1], r.actions[-1], r.dones[-1])


def test_the_learner_counts_episodes_per_scene_and_they_add_up(rooms):
    r = train(_cfg(rooms, total_frames=600, envs_per_worker=4), scene=rooms, progress=False)
    assert r.scene_curves.shape == (2, len(r.curve)) and np.array_equal(r.scene_curves.sum(0), r.curve)
    assert set(r.goals_per_scene) == {"Small-0", "Small-1"} and all(len(g) == 2 for g in r.goals_per_scene.values())
    assert r.stats["relabelled"] >= 0 and r.stats["episodes"] == int(r.curve.sum())


@pytest.mark.parametrize("multibranch", [True, False])
def test_the_synchronous_multi_scene_learner_resumes_bit_identically(rooms, tmp_path, multibranch):
    cfg = _cfg(rooms, multibranch=multibranch)
    torch.set_num_threads(cfg.threads_per_worker)  # the threads the runs leave set (train's docstring)
    full = train(cfg, scene=rooms, progress=False)
    again = train(cfg, scene=rooms, progress=False)
    ckpt = tmp_path / "run.pt"
    train(dataclasses.replace(cfg, total_frames=100), checkpoint=ckpt, scene=rooms, progress=False)
    assert load_checkpoint(ckpt)["frames"] == 100 and len(load_checkpoint(ckpt)["scene_curves"]) == 2
    resumed = train(cfg, checkpoint=ckpt, scene=rooms, progress=False)
    for other in (again, resumed):
        assert all(torch.equal(a, b) for a, b in zip(full.net.parameters(), other.net.parameters()))
        assert np.array_equal(full.curve, other.curve) and np.array_equal(full.scene_curves, other.scene_curves)
    with pytest.raises(ValueError, match="different configuration"):
        train(dataclasses.replace(cfg, multibranch=not multibranch), checkpoint=ckpt, scene=rooms, progress=False)


def test_two_hogwild_workers_train_one_multibranch_model(rooms):
    r = train(_cfg(rooms, num_workers=2, envs_per_worker=2, total_frames=400), scene=rooms, progress=False)
    assert r.frames >= 400 and sum(r.curve) == r.stats["episodes"] == int(r.scene_curves.sum())
    assert r.net.branches == 2


@pytest.mark.parametrize("change, message", [
    (dict(multibranch=True, scenes=None), "multibranch needs several scenes"),
    (dict(scenes=("Bathroom", "Bathroom")), "must not repeat"),
    (dict(scenes=("Bathroom", "Garage")), "unknown scene"),
    (dict(scenes=()), "non-empty tuple"),
    (dict(scenes=("Bathroom", "Bedroom"), goals=(1, 2)), "explicit goals"),
    (dict(scenes=("Bathroom", "Bedroom", "Kitchen"), num_workers=1, envs_per_worker=2), "cannot cover 3 scenes"),
])
def test_bad_multi_scene_configs_are_refused_with_a_clear_message(change, message):
    with pytest.raises(ValueError, match=message):
        A3CConfig(**change).validate()


# ------------------------------------------------------------------ identity, names, grid, C6

def test_a_one_scene_run_keeps_its_identity_and_a_multi_scene_identity_survives_json():
    one = A3CConfig(scene="Bathroom", num_goals=2, method="invdm+mgcl", num_workers=1, envs_per_worker=4,
                    total_frames=400, checkpoint_every=200, seed=3, invdm_coef=10.0)  # the weight the hash had
    ident = run_identity(one)
    assert "scenes" not in ident and "multibranch" not in ident
    assert identity_hash(ident) == "cfb580d0a68d007b"  # the hash this configuration had before several scenes
    multi = A3CConfig(scenes=("Bathroom", "Bedroom"), multibranch=True, method="invdm+mgcl")
    payload = json.loads(json.dumps({"config": dataclasses.asdict(multi)}))
    assert stored_identity(payload) == run_identity(multi) and run_identity(multi)["multibranch"] is True
    assert A3CConfig(**payload["config"]).scenes == ("Bathroom", "Bedroom")


def test_the_fig7_grid_lists_each_configuration_once_under_a_readable_unique_name():
    cfgs = fig7_grid(seeds=(0, 1))
    names = [run_name(c) for c in cfgs]
    assert len(names) == len(set(names))
    # per seed: all 4 scenes x {2, 4} goals x 2 models, plus 1 scene (one model), 2 and 3 scenes x 2 models
    assert len(cfgs) == 2 * (4 + 1 + 2 + 2)
    assert "Bathroom+Bedroom+Kitchen+LivingRoom-s0_2goals_invdm+mgcl_multibranch_seed0" in names
    assert "Bathroom-s0_4goals_invdm+mgcl_single-branch_seed1" in names
    assert {c.method for c in cfgs} == {"invdm+mgcl"}
    assert all(c.total_frames == FIG7_FRAMES[len(c.scenes)] for c in cfgs)
    assert not any(c.multibranch for c in cfgs if len(c.scenes) == 1)
    assert run_name(A3CConfig(scene="Bathroom")) == "Bathroom-s0_2goals_a3c_seed0"  # a one-scene run's name is unchanged
    with pytest.raises(ValueError, match="frames gives no"):
        fig7_grid({4: 1000}, scaling=(2,))


def _result(scenes, goals, multibranch, curve, oracle=100.0, seed=0, method="invdm+mgcl"):
    n = len(curve)
    return {"config": {"scenes": list(scenes), "num_goals": goals, "multibranch": multibranch, "seed": seed,
                       "scene": "Bathroom", "method": method},
            "curve": [float(x) for x in curve], "curve_frames": [2000 * (i + 1) for i in range(n)], "frames": 2000 * n,
            "scene_curves": {s: [float(x) / len(scenes) for x in curve] for s in scenes},
            "final_eval": {"oracle": {"episodes_per_2000_frames": oracle}, "random": {"episodes_per_2000_frames": 1.0}}}


ALL = ("Bathroom", "Bedroom", "Kitchen", "LivingRoom")


def test_fig7_curves_give_the_one_scene_run_to_both_models_and_split_by_scene():
    results = [_result(ALL, 2, True, [60] * 10), _result(ALL, 2, False, [40] * 10), _result(ALL[:1], 4, False, [70] * 10)]
    curves = fig7_curves(results, ALL[:1], 4, smooth=1)
    assert set(curves) == {"single-branch", "multibranch"}  # the one-scene run stands for both models
    per_scene = fig7_curves(results, ALL, 2, smooth=1, scene="Bedroom")
    assert per_scene["multibranch"][1][0, 0] == 15.0


def test_the_fig7_frames_are_what_the_rule_gives_for_the_stored_pilot():
    assert size_fig7_frames(load_results(RESULTS_DIR / "pilot-fig7"))["frames"] == FIG7_FRAMES


def test_the_baseline_frames_are_what_the_rule_gives_for_the_stored_benchmark():
    bench = json.loads((RESULTS_DIR.parent / "benchmarks" / "results" / "learners.json").read_text())
    fps = {m: bench["summary"][m]["fps_mean"] for m in FIG7_BASELINES}
    size = size_fig7_baseline_frames(FIG7_FRAMES[4], fps)
    assert size["cut"] and size["hours"] <= 10.0
    assert size["frames"] == {m: FIG7_BASELINE_FRAMES.get(m, FIG7_FRAMES[4]) for m in FIG7_BASELINES}


def test_the_default_grid_gives_the_cut_baselines_their_frames_and_explicit_frames_hold_for_all():
    grid = fig7_grid(seeds=[0], goal_counts=[2], scaling=[1, 4], models=["single-branch"],
                     methods=["a3c", "dqn", "dqn+her", "tdvn"])
    frames = {(c.method if hasattr(c, "method") else "tdvn", len(c.scenes)): c.total_frames for c in grid}
    assert frames[("a3c", 4)] == frames[("tdvn", 4)] == FIG7_FRAMES[4]
    assert frames[("dqn", 4)] == FIG7_BASELINE_FRAMES["dqn"] and frames[("dqn+her", 4)] == FIG7_BASELINE_FRAMES["dqn+her"]
    assert frames[("dqn", 1)] == FIG7_FRAMES[1]  # the cut is the four-scene runs' only
    explicit = fig7_grid({4: 50_000}, seeds=[0], goal_counts=[2], scaling=[], models=["single-branch"],
                         methods=["a3c", "dqn"])
    assert [c.total_frames for c in explicit] == [50_000, 50_000]
    two_scenes = fig7_grid(seeds=[0], goal_counts=[2], scaling=[], models=["single-branch"], methods=["dqn"],
                           scenes=FIG7_SCENES[:2])
    assert [c.total_frames for c in two_scenes] == [FIG7_FRAMES[2]]  # the cut is the stored four-scene grid's


def test_the_baselines_train_the_proposed_models_frames_unless_dqn_must_be_cut_to_fit():
    fps = {"tdvn": 1000.0, "icm": 1000.0, "a3c": 1000.0, "dqn": 250.0, "dqn+her": 250.0}
    # 3 seeds x 2 goal counts = 6 runs of each: 6 x (3 x 1000 s + 2 x 4000 s) = 18.3 hours
    full = size_fig7_baseline_frames(1_000_000, fps, budget_hours=20.0)
    assert not full["cut"] and set(full["frames"].values()) == {1_000_000}
    assert full["hours"] == pytest.approx(6 * 11_000 / 3600)
    # 10 hours: 6 x (3000 + 2 F / 250) <= 36,000 needs F <= 375,000, so 300,000 frames of DQN and DQN+HER
    cut = size_fig7_baseline_frames(1_000_000, fps, budget_hours=10.0)
    assert cut["cut"] and cut["frames"] == {"tdvn": 1_000_000, "icm": 1_000_000, "a3c": 1_000_000,
                                            "dqn": 300_000, "dqn+her": 300_000}
    assert cut["hours"] == pytest.approx(6 * 5400 / 3600)
    with pytest.raises(ValueError, match="do not fit"):
        size_fig7_baseline_frames(1_000_000, fps, budget_hours=2.0)
    with pytest.raises(ValueError, match="no frames per second for tdvn"):
        size_fig7_baseline_frames(1_000_000, {k: v for k, v in fps.items() if k != "tdvn"})


def test_fig7_method_scores_and_curves_cut_to_the_panels_shortest_run():
    def run(goals, method, curve, multibranch=False, seed=0):
        return _result(ALL, goals, multibranch, curve, seed=seed, method=method)

    results = [run(2, "invdm+mgcl", [60] * 6 + [0] * 4, True), run(2, "invdm+mgcl", [55] * 10),
               run(2, "dqn", [10] * 6), run(2, "a3c", [4] * 10), run(2, "a3c", [6] * 10, seed=1)]
    two = fig7_method_scores(results, 2)
    assert two["frames"] == 12_000 and two["methods"]["invdm+mgcl multibranch"]["mean"][0] == 60.0
    assert two["methods"]["a3c"]["mean"] == pytest.approx((5.0, np.sqrt(2), 2))  # std over seeds, ddof=1
    curves = fig7_method_curves(results, 2, smooth=1)
    assert curves["dqn"][1].shape == (1, 6) and curves["a3c"][1].shape == (2, 10)  # each method to its own shortest run

def test_the_plateau_is_the_first_smoothed_window_at_a_fraction_of_the_runs_own_best():
    r = _result(ALL, 4, True, [0] * 10 + [10] * 10 + [20] * 30)
    assert plateau_frame(r, 0.9, window=1) == 42_000  # window 21 is the first at 18 or more
    # over 5 windows, 18 needs four 20s and one 10: the windows 20-24, dated by the last
    assert plateau_frame(r, 0.9, window=5) == 48_000
    assert plateau_frame(_result(ALL, 4, True, [0] * 40)) is None
    with pytest.raises(ValueError, match="fraction"):
        plateau_frame(r, 0.0)


def _pilot_run(multibranch, curve, seconds):
    r = _result(ALL, 4, multibranch, curve)
    r.update(name="pilot-" + ("multibranch" if multibranch else "single-branch"), train_wall_time_s=seconds)
    return r


def test_the_fig7_frames_follow_the_stated_rule_from_a_pilot():
    # multibranch: nothing for 600k frames, then 50 per window; single-branch: 10 throughout. 2.4M frames each,
    # in 2400 s (1000 frames/s) and 1200 s (2000 frames/s).
    pilot = [_pilot_run(True, [0] * 300 + [50] * 900, 2400.0), _pilot_run(False, [10] * 1200, 1200.0)]
    s = size_fig7_frames(pilot, budget_hours=8.0)
    # 45 over 25 windows needs 23 of them at 50: windows 301-323, dated 646,000; rounded up, 700,000
    assert (s["better"], s["plateau"], s["cut"]) == ("multibranch", 646_000, False)
    # 1, 2, 3 scenes: 1/8, 3/8, 6/8 of 700k (the Fig. 6 budgets 0.3, 0.9, 1.8 of 2.4M), rounded up to 100k
    assert s["frames"] == {1: 100_000, 2: 300_000, 3: 600_000, 4: 700_000}
    # per seed: 4 scenes 2 x (350 + 700) s, 1 scene 50, 2 scenes 150 + 300, 3 scenes 300 + 600: 3500 s
    assert s["hours"] == pytest.approx(3 * 3500 / 3600)
    cut = size_fig7_frames(pilot, budget_hours=2.0)  # 600k costs 3050 s a seed, 500k 2450, 400k 2000
    assert cut["cut"] and cut["frames"] == {1: 100_000, 2: 200_000, 3: 300_000, 4: 400_000}
    assert cut["hours"] == pytest.approx(3 * 2000 / 3600)
    with pytest.raises(ValueError, match="one run of each model"):
        size_fig7_frames(pilot[:1])
    with pytest.raises(ValueError, match="never learned"):
        size_fig7_frames([_pilot_run(True, [0] * 100, 100.0), _pilot_run(False, [0] * 100, 100.0)])


def test_a_multi_scene_checkpoint_is_evaluated_in_each_scene_and_overall(tmp_path, capsys):
    from mgvn.__main__ import main

    cfg = A3CConfig(scenes=("Bathroom", "Bedroom"), multibranch=True, num_goals=2, method="invdm+mgcl", num_workers=1,
                    envs_per_worker=2, total_frames=20, checkpoint_every=10)
    train(cfg, checkpoint=tmp_path / "two.pt", progress=False)
    assert main(["evaluate", str(tmp_path / "two.pt"), "--frames", "200", "--episodes-per-goal", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["per_scene"]) == {"Bathroom-0", "Bedroom-0"}
    for policy in ("greedy", "sampling", "random", "oracle"):
        values = [out["per_scene"][s][policy]["episodes_per_2000_frames"] for s in out["per_scene"]]
        assert out["overall"][policy]["episodes_per_2000_frames"] == pytest.approx(np.mean(values))
    assert out["overall"]["greedy"]["episodes"] == 2 * 2  # one episode per goal, 2 goals in each of 2 scenes


# ------------------------------------------------------------------ the exercises' checkers

def test_the_branch_selection_checker_accepts_the_reference_and_rejects_plausible_mistakes():
    from mgvn.exercises import check_branch_selection

    def right(x, w, b, s):
        return torch.bmm(x.unsqueeze(1), w[s]).squeeze(1) + b[s]

    assert "agree" in check_branch_selection(right)
    wrong = {
        "branch 0 for all": lambda x, w, b, s: x @ w[0] + b[0],
        "the first sample's scene for all": lambda x, w, b, s: x @ w[s[0]] + b[s[0]],
        "no bias": lambda x, w, b, s: torch.bmm(x.unsqueeze(1), w[s]).squeeze(1),
        "bias of branch 0": lambda x, w, b, s: torch.bmm(x.unsqueeze(1), w[s]).squeeze(1) + b[0],
        "transposed weight": lambda x, w, b, s: torch.bmm(x.unsqueeze(1), w[s].transpose(1, 2)).squeeze(1) + b[s],
        "detached": lambda x, w, b, s: right(x, w, b, s).detach(),
        "every branch summed": lambda x, w, b, s: torch.einsum("ni,sio->no", x, w) + b.sum(0),
    }
    for name, fn in wrong.items():
        with pytest.raises((AssertionError, RuntimeError)):
            check_branch_selection(fn)
            pytest.fail(f"accepted: {name}")


def test_the_per_scene_parameters_checker_wants_exactly_the_fully_connected_layers():
    from mgvn.exercises import check_per_scene_parameters

    fc = ["encoder.fc", "fc_a", "action_predictor.0", "action_predictor.2", "policy", "value"]
    right = [f"{m}.{p}" for m in fc for p in ("weight", "bias")]
    assert "per-scene" in check_per_scene_parameters(right)
    for wrong in (right[2:], right + ["lstm.weight_ih"], right + ["encoder.conv1.weight"], right + ["fc_b.weight"]):
        with pytest.raises(AssertionError):
            check_per_scene_parameters(wrong)


# ------------------------------------------------------------------ it learns

def test_one_multibranch_agent_learns_two_tiny_rooms(rooms):
    """InvDM+MgCl, multibranch, one synchronous learner of 8 environments (4 per room), 2 goals per room."""
    cfg = _cfg(rooms, envs_per_worker=8, total_frames=24_000, checkpoint_every=10 ** 9, seed=0)
    r = train(cfg, scene=rooms, progress=False)
    for k, room in enumerate(rooms):
        goals = r.goals_per_scene[room.name]
        random = evaluate_frames(room, RandomPolicy(), goals, 4000)
        learned = evaluate_frames(room, NetworkPolicy(r.net, room, greedy=False, branch=k), goals, 4000)
        oracle = evaluate_frames(room, ShortestPathPolicy(room), goals, 4000)
        assert learned > random + 0.25 * (oracle - random), (room.name, random, learned, oracle)
