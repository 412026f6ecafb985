"""Trained agents kept with the book: a finished run's network, small, and loaded without unpickling code.

The stored grids keep their results, not their networks (a run's checkpoints stay on the machine that
trained it). A chapter that shows a trained agent acting reads one of these files instead of training it
live: the network's weights in float16 (half the bytes of float32; :func:`load_agent` returns float32
copies), the run's configuration, the name and ``final_eval`` of the result it belongs to, and the
provenance of the export. ``torch.load(weights_only=True)`` reads it: tensors and plain values only.

    python -m mgvn export-agent RESULT.json CHECKPOINT.final.pt results/agents/NAME.pt
    agent = load_agent(AGENTS_DIR / "NAME.pt"); agent.net, agent.config, agent.result_name
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from .runs import provenance, read_result, save_checkpoint

AGENTS_DIR = Path(__file__).resolve().parents[1] / "results" / "agents"
FORMAT = "mgvn-agent-1"


@dataclasses.dataclass(frozen=True)
class Agent:
    """A committed agent: its network (float32, eval mode), the run's config, and where it came from."""

    net: torch.nn.Module
    config: object
    result_name: str
    final_eval: dict
    provenance: dict
    source: dict


def config_from_stored(stored: dict, payload: dict | None = None):
    """The config dataclass of a stored run (a result's or a checkpoint's ``config`` dict); lists become tuples."""
    from .runner import learner_of

    payload = payload or {"config": stored}
    spec = learner_of(payload)
    if spec.legacy_fields is not None:
        stored = spec.legacy_fields(stored, payload)
    fields = {f.name for f in dataclasses.fields(spec.config_type)}
    raw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in stored.items() if k in fields}
    return spec.config_type(**raw), spec


def export_agent(result_path: str | Path, checkpoint_path: str | Path, out_path: str | Path) -> Path:
    """Write the agent of ``result_path``'s run from its final checkpoint to ``out_path``; return the path.

    The checkpoint must be that run's: its configuration must equal the result's, and the network must
    load into the learner's architecture. Refuses to overwrite nothing silently: an existing ``out_path``
    is replaced atomically.
    """
    from .evaluation import read_checkpoint

    result = read_result(result_path)
    ckpt = read_checkpoint(checkpoint_path, scene_learner=False)  # any learner's; the result names which
    cfg, spec = config_from_stored(result["config"], result)
    mine, _ = config_from_stored(ckpt["config"], {"config": ckpt["config"], "learner": result.get("learner")})
    if dataclasses.asdict(mine) != dataclasses.asdict(cfg):
        diff = sorted(k for k, v in dataclasses.asdict(cfg).items() if dataclasses.asdict(mine).get(k) != v)
        raise ValueError(f"{checkpoint_path} is not the checkpoint of {result_path}: their configs differ in "
                         f"{', '.join(diff)}")
    if spec.network is None:
        raise ValueError(f"the {spec.name} learner registers no network to load an agent into")
    net = spec.network(cfg)
    net.load_state_dict(ckpt["model"])  # the checkpoint fits the architecture
    payload = {
        "format": FORMAT,
        "model": {k: (v.half() if v.is_floating_point() else v) for k, v in net.state_dict().items()},
        "config": json.dumps(dataclasses.asdict(cfg)),
        "learner": spec.name,
        "result_name": result["name"],
        "final_eval": json.dumps(result.get("final_eval")),
        "source": json.dumps({"result": Path(result_path).name, "frames": result.get("frames"),
                              "result_provenance": result.get("provenance")}),
        "provenance": json.dumps(provenance()),
    }
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, payload)
    return out


def load_agent(path: str | Path) -> Agent:
    """A committed agent (:func:`export_agent`), its network in float32 and eval mode; clear errors for other files."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such agent file (the committed ones are in {AGENTS_DIR})")
    try:
        d = torch.load(path, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unreadable file is reported the same way
        raise ValueError(f"{path}: not an agent file ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
                         ) from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise ValueError(f"{path}: not an agent file of this mgvn (no format {FORMAT!r}); export one with "
                         "python -m mgvn export-agent")
    stored = json.loads(d["config"])
    cfg, spec = config_from_stored(stored, {"config": stored, "learner": d["learner"]})
    net = spec.network(cfg)
    net.load_state_dict({k: (v.float() if v.is_floating_point() else v) for k, v in d["model"].items()})
    return Agent(net.eval(), cfg, d["result_name"], json.loads(d["final_eval"]) or {}, json.loads(d["provenance"]),
                 json.loads(d["source"]))
