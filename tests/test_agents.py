"""Committed agents (``mgvn.agents``): a finished run's network exported small and loaded back."""

import json

import numpy as np
import pytest
import torch

from mgvn.__main__ import main
from mgvn.a3c import A3CConfig
from mgvn.agents import export_agent, load_agent
from mgvn.runner import final_checkpoint_path, learner_for, run_one
from mgvn.scenes.graph import load_scene


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = A3CConfig(scene="Bathroom", num_goals=2, method="invdm+mgcl", total_frames=1000, num_workers=1,
                    envs_per_worker=4, checkpoint_every=500, threads_per_worker=1)
    path = run_one(cfg, out, eval_frames=400, eval_episodes_per_goal=2)
    return cfg, path, final_checkpoint_path(out, cfg)


def test_an_exported_agent_acts_as_the_trained_network_and_is_half_the_bytes(finished, tmp_path, capsys):
    cfg, result, ckpt = finished
    assert main(["export-agent", str(result), str(ckpt), str(tmp_path / "agent.pt")]) == 0
    assert "wrote" in capsys.readouterr().out
    agent = load_agent(tmp_path / "agent.pt")
    assert agent.config == cfg and agent.result_name == json.loads(result.read_text())["name"]
    assert agent.source["result"] == result.name and agent.provenance["torch"] == torch.__version__
    stored = torch.load(tmp_path / "agent.pt", weights_only=True)
    assert all(v.dtype == torch.float16 for v in stored["model"].values() if v.is_floating_point())
    assert (tmp_path / "agent.pt").stat().st_size < 0.6 * sum(v.numel() * 4 for v in stored["model"].values())
    spec = learner_for(cfg)
    full = spec.network(cfg)
    full.load_state_dict(torch.load(ckpt, weights_only=True)["model"])
    for k, v in full.state_dict().items():  # float16 rounding of the float32 weights, nothing else
        if v.is_floating_point():
            torch.testing.assert_close(agent.net.state_dict()[k], v, rtol=1e-3, atol=1e-4)
    scene = load_scene("Bathroom")
    goals = scene.choose_goals(2, 0)
    states = np.arange(0, scene.num_states, 7)
    targets = np.resize(goals, len(states))
    p_agent = spec.policy(agent.net, scene, False, None).action_probs(states, targets)
    p_full = spec.policy(full.eval(), scene, False, None).action_probs(states, targets)
    np.testing.assert_allclose(p_agent, p_full, atol=2e-3)  # it acts as the trained network

def test_a_checkpoint_of_another_run_or_a_file_that_is_no_agent_is_refused(finished, tmp_path):
    cfg, result, ckpt = finished
    other = json.loads(result.read_text())
    other["config"]["seed"] = 7
    (tmp_path / "other.json").write_text(json.dumps(other))
    with pytest.raises(ValueError, match="not the checkpoint of .*differ in seed"):
        export_agent(tmp_path / "other.json", ckpt, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="not an agent file of this mgvn"):
        load_agent(ckpt)  # a training checkpoint is not an agent file
    (tmp_path / "junk.pt").write_bytes(np.arange(10).tobytes())
    with pytest.raises(ValueError, match="not an agent file"):
        load_agent(tmp_path / "junk.pt")
    with pytest.raises(FileNotFoundError, match="no such agent file"):
        load_agent(tmp_path / "missing.pt")


def test_every_committed_agent_loads_and_belongs_to_its_stored_result():
    import dataclasses

    from mgvn.agents import AGENTS_DIR, config_from_stored
    from mgvn.runs import read_result

    files = sorted(AGENTS_DIR.glob("*.pt"))
    assert files, f"no agent file in {AGENTS_DIR}"  # chapter 6 loads one
    results: dict[str, list] = {}  # a pilot's folders may hold runs of one name (a rerun beside its first run)
    for p in AGENTS_DIR.parent.glob("**/*.json"):
        results.setdefault(p.stem, []).append(p)
    for path in files:
        agent = load_agent(path)
        assert agent.result_name in results, f"{path.name}: no stored result {agent.result_name}.json"
        owners = []
        for candidate in results[agent.result_name]:
            stored = read_result(candidate)
            cfg, _ = config_from_stored(stored["config"], stored)
            if dataclasses.asdict(agent.config) == dataclasses.asdict(cfg) and agent.final_eval == stored["final_eval"]:
                owners.append(candidate)
        assert owners, f"{path.name}: no stored {agent.result_name}.json with its configuration and final_eval"
        assert agent.source["result"] in {p.name for p in owners}
        stored = read_result(owners[0])
        assert agent.source["frames"] == stored["frames"]
        assert not any(torch.isnan(v).any() for v in agent.net.state_dict().values() if v.is_floating_point())
