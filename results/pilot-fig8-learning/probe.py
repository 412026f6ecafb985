"""Linear probes of the frozen features: pose, and distance to a target (mgvn.generalisation.probe.probe_report).

    python results/pilot-fig8-learning/probe.py [OUT.json [KIND ...]]

Fig. 8's four training rooms of 4 (seed 0 of each category) and its four held-out rooms (seed
100); features: the pretrained EfficientNet-Lite0 (the model's), the same architecture with
random weights, and 21 x 21 pixels (KIND: any of pretrained, random-init, pixels; default all
three); each probe also on shuffled labels. Writes the report with
provenance and wall time.
"""
import json
import os
import sys
import time
from pathlib import Path

from mgvn.generalisation.probe import probe_report
from mgvn.generalisation.train import held_out_rooms, training_rooms
from mgvn.runs import provenance

out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "probe.json"
t0 = time.time()
kinds = tuple(sys.argv[2:]) or ("pretrained", "random-init", "pixels")
rep = probe_report(training_rooms(4), held_out_rooms(), kinds=kinds)
rep["wall_time_s"] = time.time() - t0
rep["command"] = " ".join(sys.argv)
rep["provenance"] = provenance()
tmp = out.with_suffix(".json.tmp")
tmp.write_text(json.dumps(rep, indent=1))
os.replace(tmp, out)
for kind, v in rep["features"].items():
    for tag in ("labels", "shuffled_labels"):
        x = v[tag]
        print(f"{kind:12s} {tag:16s} pos R2 {x['pose']['position_r2']:.3f} heading {x['pose']['heading_accuracy']:.3f} "
              + " ".join(f"{k[9:]} {x[k]['distance_r2']:.3f} (target only {x[k]['target_only_r2']:.3f})"
                         for k in x if k.startswith("distance")))
print(f"{rep['wall_time_s']:.0f} s")
