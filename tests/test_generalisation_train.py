"""The generalisation learner (Sec. IV, Fig. 8): its rooms, its two updates, and that it learns a tiny task.

Learning budget (measured on this 2-core machine while other work shared the cores): two
48-state ``small_room(4, 3)`` rooms, 2 goals each, 16 environments, seed 0. A3C+Loop+Mapper
went from 20 episodes per 2000 frames (random: 17-20) to 221 at 40-50k frames and 249 at
50-60k; its greedy policy then scored 308 and 351 of the oracle's 397 and 411.
"""

import dataclasses

import numpy as np
import pytest
import torch

from mgvn.evaluation import RandomPolicy, ShortestPathPolicy, evaluate_frames
from mgvn.generalisation import train as gtrain
from mgvn.generalisation.train import (FIG8_ROOM_COUNTS, METHODS, Episodes, FeaturePolicy, GeneralisationConfig,
                                       parse_room, room_set, held_out_rooms, training_rooms)
from mgvn.scenes.graph import build_graph
from mgvn.scenes.spec import small_room


@pytest.fixture(scope="module")
def tiny_rooms():
    return [build_graph(small_room(4, 3, s)) for s in (0, 1)]


def test_test_rooms_are_in_no_training_set_and_training_sets_nest():
    for n in FIG8_ROOM_COUNTS:
        rooms = training_rooms(n)
        assert len(set(rooms)) == n
        assert not set(rooms) & set(held_out_rooms())
        assert {parse_room(r)[0] for r in rooms} == {parse_room(r)[0] for r in held_out_rooms()}  # every category
    assert training_rooms(4) == training_rooms(8)[:4] and training_rooms(12) == training_rooms(16)[:12]
    assert sorted(parse_room(r)[1] for r in training_rooms(16)) == [0] * 4 + [1] * 4 + [2] * 4 + [3] * 4


@pytest.mark.parametrize("bad", ["Kitchen", "Garage-1", "Kitchen-x", "-3"])
def test_a_bad_room_name_is_refused(bad):
    with pytest.raises(ValueError, match="category"):
        parse_room(bad)


def test_bad_configurations_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="method"):
        GeneralisationConfig(method="a3c").validate()
    with pytest.raises(ValueError, match="envs"):
        GeneralisationConfig(rooms=16, envs=8).validate()
    with pytest.raises(ValueError, match="aux_update"):
        GeneralisationConfig(aux_update="sometimes").validate()
    assert set(METHODS.values()) == {"a3c", "a3c+invdm", "a3c+loop", "a3c+mapper", "a3c+loop+mapper"}


def test_episode_memory_labels_revisits_and_forgets_at_an_episode_start():
    ep = Episodes(2)
    walk = [(5, 7), (6, 7), (5, 7), (5, 8)]  # env 0 returns to 5 after 2 steps; env 1 stands on 7 twice
    starts = [(True, True), (False, False), (False, False), (False, True)]
    labels = [ep.step(np.array(s), np.array(r)) for s, r in zip(walk, starts)]
    assert [int(x[0]) for x in labels] == [3, 3, 0, 0]  # first, first, revisit after 2, revisit after 1
    assert [int(x[1]) for x in labels] == [3, 0, 0, 3]  # a new episode at step 3: state 8 is a first visit
    assert ep.states == [[5, 6, 5, 5], [8]]


def _rollout(tiny_rooms, cfg):
    scene_set, feats, goals = room_set(cfg, tiny_rooms)
    env = gtrain.MultiSceneNavigation(scene_set, goals, cfg.envs, seed=0)
    torch.manual_seed(0)
    net = gtrain.network(cfg)
    episodes = Episodes(cfg.envs)
    r, *_ = gtrain._rollout(net, env, feats, env.goals, net.initial_state(cfg.envs),
                            torch.full((cfg.envs,), -1, dtype=torch.long), torch.ones(cfg.envs, dtype=torch.bool),
                            episodes, torch.Generator().manual_seed(0), cfg)
    return net, feats, episodes, r


def test_the_alternate_update_steps_each_loss_with_its_own_clipped_gradient_and_statistics(tiny_rooms):
    cfg = GeneralisationConfig(method="gen-a3c+loop+mapper", rooms=2, envs=4, num_goals=2, t_max=6)
    net, feats, episodes, r = _rollout(tiny_rooms, cfg)
    params = list(net.parameters())
    # the two gradients by hand, at the weights before the update
    logits, values, loop_logits, _ = net.unroll(feats[r["states"]], feats[r["goals"]], r["prev_actions"],
                                                r["start_state"], r["reset"])
    returns = gtrain.n_step_returns(r["rewards"], r["dones"], r["bootstrap"], cfg.gamma)
    pl, vl, en = gtrain.a3c_losses(logits, values, r["actions"], returns)
    a3c = (pl + cfg.value_coef * vl - cfg.ent_coef * en) / r["actions"].numel()
    aux, _ = gtrain._aux_loss(net, cfg, r, loop_logits, feats, episodes, np.random.default_rng(3))

    def clipped(loss):
        g = [torch.zeros_like(p) if x is None else x
             for p, x in zip(params, torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True))]
        norm = float(torch.linalg.vector_norm(torch.stack([x.double().norm() for x in g])))  # float64: exact enough
        return [x * min(1.0, cfg.max_grad_norm / (norm + 1e-6)) for x in g], norm

    g_a3c, n_a3c = clipped(a3c)
    g_aux, n_aux = clipped(aux)
    assert n_a3c > cfg.max_grad_norm or n_aux > cfg.max_grad_norm  # the clip acts: the test sees it
    before = [p.detach().clone() for p in params]
    optimizers, square_avg = gtrain._optimizers(cfg, net)
    stats = gtrain.update(net, cfg, r, feats, episodes, optimizers, np.random.default_rng(3))
    assert stats["grad_norm"] == pytest.approx(n_a3c, rel=2e-4)  # float32 norms of ~1M values
    assert stats["aux_grad_norm"] == pytest.approx(n_aux, rel=2e-4)
    a = 1 - cfg.rmsprop_alpha
    for v, g in zip(square_avg[0], g_a3c):  # from zero: v = (1 - alpha) g^2, A3C's gradient alone
        torch.testing.assert_close(v, a * g * g, rtol=1e-4, atol=1e-12)
    for v, g in zip(square_avg[1], g_aux):
        torch.testing.assert_close(v, a * g * g, rtol=1e-4, atol=1e-12)
    lr, eps = cfg.lr, cfg.rmsprop_eps
    for p, p0, g1, g2 in zip(params, before, g_a3c, g_aux):
        step = lr * g1 / ((a * g1 * g1).sqrt() + eps) + cfg.aux_lr_scale * lr * g2 / ((a * g2 * g2).sqrt() + eps)
        torch.testing.assert_close(p.detach(), p0 - step, rtol=1e-4, atol=1e-6)


def test_the_joint_update_is_one_step_on_the_summed_loss(tiny_rooms):
    cfg = GeneralisationConfig(method="gen-a3c+mapper", rooms=2, envs=4, num_goals=2, aux_update="joint")
    net, feats, episodes, r = _rollout(tiny_rooms, cfg)
    optimizers, square_avg = gtrain._optimizers(cfg, net)
    stats = gtrain.update(net, cfg, r, feats, episodes, optimizers, np.random.default_rng(0))
    assert "aux_grad_norm" not in stats
    assert all(float(v.abs().sum()) == 0 for v in square_avg[1])  # the second statistics stay unused


@pytest.mark.learning
def test_a3c_with_loop_and_mapper_learns_two_tiny_rooms(tiny_rooms):
    cfg = GeneralisationConfig(method="gen-a3c+loop+mapper", rooms=2, envs=16, num_goals=2, total_frames=50_000,
                               checkpoint_every=0)
    res = gtrain.train(cfg, progress=False, rooms=tiny_rooms)
    where, local = res.scene_set.local_ids(res.goals)
    assert res.curve[:3].mean() < 40  # starts near the random walk's 17-20
    for k, room in enumerate(tiny_rooms):
        goals = local[where == k]
        random = evaluate_frames(room, RandomPolicy(), goals, 10_000)
        oracle = evaluate_frames(room, ShortestPathPolicy(room), goals, 10_000)
        learned = max(evaluate_frames(room, FeaturePolicy(res.net, room, greedy), goals, 10_000)
                      for greedy in (True, False))
        assert learned > 0.4 * oracle > 4 * random, (room.name, learned, oracle, random)


def test_a_checkpointed_run_resumes_to_the_same_length_and_refuses_another_configuration(tiny_rooms, tmp_path):
    cfg = GeneralisationConfig(method="gen-a3c+loop", rooms=2, envs=4, num_goals=2, total_frames=400,
                               checkpoint_every=200)
    ckpt = tmp_path / "run.pt"
    first = gtrain.train(cfg, checkpoint=ckpt, progress=False, rooms=tiny_rooms)
    assert ckpt.exists() and first.frames == 400
    longer = gtrain.train(dataclasses.replace(cfg, total_frames=800), checkpoint=ckpt, progress=False, rooms=tiny_rooms)
    assert longer.frames == 800 and len(longer.curve) == 1 and longer.curve[0] >= first.curve[0]
    with pytest.raises(ValueError, match="different configuration"):
        gtrain.train(dataclasses.replace(cfg, lr=1e-3), checkpoint=ckpt, progress=False, rooms=tiny_rooms)


# ------------------------------------------------------------------ chapter 7's checkers

def _labels_from(gap_of, states):
    """A labeller built from a per-step gap rule, to write plausible wrong answers compactly."""
    out = []
    for t, s in enumerate(states):
        earlier = [i for i in range(t) if states[i] == s]
        out.append(gap_of(t, earlier))
    return out


def _boundaries(gap, near_le=False, far_lt=False):
    if near_le:
        return 0 if gap <= 10 else 1 if gap <= 100 else 2
    if far_lt:
        return 0 if gap < 10 else 1 if gap < 100 else 2
    return 0 if gap < 10 else 1 if gap <= 100 else 2


def test_the_loop_label_checker_accepts_the_reference_and_a_plain_loop():
    from mgvn.exercises import check_loop_labels
    from mgvn.generalisation import loop_closure_labels

    assert "agree" in check_loop_labels(loop_closure_labels)
    assert "agree" in check_loop_labels(
        lambda st: _labels_from(lambda t, e: 3 if not e else _boundaries(t - e[-1]), st))


@pytest.mark.parametrize("wrong", [
    lambda t, e: 3 if not e else _boundaries(t - e[0]),  # counts from the first visit, not the last
    lambda t, e: 3 if not e else _boundaries(t - e[-1], near_le=True),  # a gap of 10 as "under 10"
    lambda t, e: 3 if not e else _boundaries(t - e[-1], far_lt=True),  # a gap of 100 as "over 100"
    lambda t, e: 3 if not e else _boundaries(t - e[-1] + 1),  # off by one step
    lambda t, e: 0 if not e else _boundaries(t - e[-1]),  # the paper's numbering mixed up
], ids=["from-first-visit", "10-is-near", "100-is-far", "off-by-one", "first-visit-class"])
def test_the_loop_label_checker_rejects_plausible_mistakes(wrong):
    from mgvn.exercises import check_loop_labels

    with pytest.raises(AssertionError, match="case"):
        check_loop_labels(lambda st: _labels_from(wrong, st))


def test_the_matching_label_checker_accepts_the_reference_and_rejects_boundary_mistakes():
    from mgvn.exercises import check_matching_label
    from mgvn.generalisation import matching_label

    assert "agree" in check_matching_label(matching_label)
    for wrong in (lambda d: 0 if d <= 10 else 1 if d < 30 else 2, lambda d: 0 if d < 10 else 1 if d <= 30 else 2,
                  lambda d: 0 if d < 10 else 1 if d < 29 else 2, lambda d: 1 if d < 10 else 2 if d < 30 else 3):
        with pytest.raises(AssertionError, match="distance"):
            check_matching_label(wrong)


# ------------------------------------------------------------------ through the grid runner

def test_a_fig8_run_goes_through_the_runner_with_its_held_out_evaluation(tmp_path, monkeypatch):
    import json

    from mgvn.claims import fig8_claim_cells
    from mgvn.experiments import fig8_grid, load_results
    from mgvn.runner import attempt_run

    monkeypatch.setattr(gtrain, "held_out_rooms", lambda: ("Bathroom-100",))  # one held-out room keeps it short
    cfg, = fig8_grid({1: 400}, seeds=[0], room_counts=[1], methods=["gen-a3c+loop"], envs=2, test_episodes_per_goal=2,
                     mgcl=False)
    first = attempt_run(cfg, tmp_path, eval_frames=400, eval_episodes_per_goal=1)
    assert first["status"] == "trained" and first["run"] == "rooms1_5goals_gen-a3c+loop_seed0"
    payload = json.loads((tmp_path / f"{first['run']}.json").read_text())
    assert payload["learner"] == "generalisation" and payload["frames"] == 400
    held = payload["held_out_eval"]
    assert held["rooms"] == ["Bathroom-100"] and held["max_steps"] == gtrain.TEST_MAX_STEPS
    assert held["oracle"]["success_rate"] == 1.0 and 0 <= held["sampling"]["success_rate"] <= 1
    controls = held["controls"]  # the test's controls, in the training rooms and the held-out ones
    assert set(controls) == {"protocol", "training", "held_out"} and set(controls["training"]["per_room"]) == {"Bathroom-0"}
    best = controls["held_out"]["best_control"]
    assert controls["held_out"]["excess"] == pytest.approx(controls["held_out"]["policy"] - controls["held_out"][best])
    assert payload["scenes"] == ["Bathroom-0"] and (tmp_path / "checkpoints" / f"{first['run']}.final.pt").exists()
    assert attempt_run(cfg, tmp_path, eval_frames=400, eval_episodes_per_goal=1)["status"] == "done"  # skipped
    from mgvn.agents import export_agent, load_agent  # its network exported as an agent (chapter 7 loads one)

    ckpt = tmp_path / "checkpoints" / f"{first['run']}.final.pt"
    agent = load_agent(export_agent(tmp_path / f"{first['run']}.json", ckpt, tmp_path / "agent.pt"))
    assert agent.config == cfg and agent.result_name == first["run"] and agent.final_eval == payload["final_eval"]
    trained = torch.load(ckpt, weights_only=True)["model"]
    for k, v in agent.net.state_dict().items():  # float16 rounding of the trained weights, nothing else
        torch.testing.assert_close(v, trained[k].to(v.dtype), rtol=1e-3, atol=1e-4)
    cells = fig8_claim_cells(load_results(tmp_path))
    assert all(not c for c in cells.values())  # gen-a3c+loop alone is no cell of any C8 claim


# ------------------------------------------------------------------ sizing the grid

def _speed_run(method, frames, wall_s):
    return {"config": {"method": method, "rooms": 4}, "frames": frames, "train_wall_time_s": wall_s}


def test_fig8_frames_rule_by_hand():
    from mgvn.experiments import FIG8_METHODS, FIG8_ROOM_COUNTS, size_fig8_frames

    # every model at 1,000 frames/s: 5 ms per frame; 3 seeds x 4 room counts = 12 runs per model;
    # 10 h within 5% is 37,800 s, so F <= 37,800 s / (12 x 5 ms) = 630,000 -> 500,000, costing 8.33 h
    runs = [_speed_run(m, 100_000, 100.0) for m in FIG8_METHODS[1:]]
    runs += [_speed_run("gen-a3c", 100_000, 50.0), _speed_run("gen-a3c", 100_000, 150.0)]  # 2000 and 667 -> 1000
    size = size_fig8_frames(runs)
    assert size["fps"]["gen-a3c"] == pytest.approx(1000.0)  # frames over wall time, not the mean of the speeds
    assert size["ms_per_frame"] == pytest.approx(5.0)
    assert size["frames"] == {k: 500_000 for k in FIG8_ROOM_COUNTS}
    assert size["hours"] == pytest.approx(12 * 500_000 * 5e-3 / 3600)
    # at 4.12 ms per frame, 750,000 frames cost 10.3 h: "about 10 hours" (within 5%) accepts it ...
    runs = [_speed_run(m, 100_000, 82.4) for m in FIG8_METHODS]
    assert size_fig8_frames(runs)["frames"][4] == 750_000
    # ... and at 4.5 ms (11.25 h) it does not
    assert size_fig8_frames([_speed_run(m, 100_000, 90.0) for m in FIG8_METHODS])["frames"][4] == 500_000
    with pytest.raises(ValueError, match="gen-a3c\\+mapper"):
        size_fig8_frames([r for r in runs if r["config"]["method"] != "gen-a3c+mapper"])
    with pytest.raises(ValueError, match="not even 250,000"):
        size_fig8_frames(runs, budget_hours=1.0)


def test_the_500k_grid_frames_are_what_the_budget_rule_gives_for_the_stored_first_cell():
    from mgvn.experiments import FIG8_BUDGET_FRAMES, RESULTS_DIR, load_results, size_fig8_frames

    first_cell = load_results(RESULTS_DIR / "fig8-750k")
    assert {(r["config"]["rooms"], r["config"]["seed"], r["frames"]) for r in first_cell} == {(4, 0, 750_000)}
    assert size_fig8_frames(first_cell)["frames"] == FIG8_BUDGET_FRAMES
    assert {r["frames"] for r in load_results(RESULTS_DIR / "fig8-500k")} == {500_000}


def test_the_fig8_frames_are_the_frames_rule_on_the_stored_learning_pilots():
    """FIG8_FRAMES[k] is F(k) of the pilot of the grid's learner (A3C+Loop+Mapper, MgCl, FIG8_ENVS environments);
    a number of rooms whose pilot gave no F has none."""
    from mgvn.experiments import FIG8_ENVS, FIG8_FRAMES, FIG8_MGCL, complete_curve, fig8_pilots
    from mgvn.generalisation.frames_rule import training_frames

    pilots = fig8_pilots()
    assert all(r["config"]["envs"] == FIG8_ENVS and r["config"]["mgcl"] == FIG8_MGCL for r in pilots.values())
    assert set(FIG8_FRAMES) <= set(pilots)
    for k, r in pilots.items():
        f, _ = training_frames(complete_curve(r), r["final_eval"]["oracle"]["episodes_per_2000_frames"])
        assert FIG8_FRAMES.get(k) == f, k


def test_fig8_pilots_selects_the_grids_learner_and_refuses_two_of_one_count(tmp_path):
    import json

    from mgvn.experiments import fig8_pilots

    def write(name, rooms, **cfg):
        d = tmp_path / name
        d.mkdir()
        config = {"method": "gen-a3c+loop+mapper", "rooms": rooms, "envs": 64, "mgcl": True,
                  "lr": GeneralisationConfig().lr, **cfg}
        (d / f"rooms{rooms}_5goals_gen-a3c+loop+mapper_mgcl_seed20.json").write_text(json.dumps({"config": config}))

    write("a", 4)
    write("b", 4, envs=16)  # another learner: not the grid's
    write("c", 4, lr=0.0014)
    write("d", 8)
    assert {k: r["pilot_dir"] for k, r in fig8_pilots(tmp_path).items()} == {4: "a", 8: "d"}
    write("e", 8)
    with pytest.raises(ValueError, match="two pilots of 8 rooms"):
        fig8_pilots(tmp_path)
