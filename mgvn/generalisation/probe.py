"""Linear probes of the frozen features (:func:`mgvn.features.scene_features`): what they tell the policy.

The generalisation model (Sec. IV, Fig. 3) never trains its feature extractor, so what its
policy can learn about "where am I" and "how far is the target" is bounded by what the frozen
features ``f_s`` (and ``concat(f_s, f_g)``) carry. These probes measure it on states the fit
never saw:

- :func:`pose_probe`: ridge regression of the position (x and z, the floor plane; the
  ``x, y`` columns of :attr:`SceneGraph.poses`) and a linear classifier (ridge on one-hot
  targets, argmax) of the heading (4 classes, chance 0.25) from ``f_s``, per room;
- :func:`distance_probe`: ridge regression of the shortest-path distance ``d(s, t)`` (actions)
  from a state to a target, from the features of the pair: ``concat(f_s, f_t)`` (what the
  policy's pair layers read; a linear read-out of it is additive, ``a(f_s) + b(f_t)``) and
  ``concat(f_s, f_t, f_s * f_t)`` (adds the products a similarity needs); held-out states in the
  same rooms, or (``test_rooms``) rooms never fitted on.

Every score comes with its floors: the same probe on the features of a randomly initialised
backbone (:func:`random_backbone_features`), on downsampled pixels (:func:`pixel_features`), and
on shuffled labels (the labels permuted among the fitted states). :func:`probe_report` runs them
all. The fits are closed-form ridge (numpy), the strength chosen on a validation part of the
fitted states.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..scenes.graph import SceneGraph

__all__ = ["LAMBDAS", "r2_scores", "ridge_path", "ridge_fit_predict", "fit_probe", "split_states", "pose_labels", "pose_probe",
           "distance_pairs", "principal_axes", "distance_probe", "random_backbone_features", "pixel_features", "probe_report"]

LAMBDAS = 10.0 ** np.arange(-1, 7)
"""Ridge strengths tried (on standardised features), the best on the validation states kept."""


def r2_scores(Y: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``(K,)`` coefficient of determination of each column of ``P`` against ``Y`` (both ``(n, K)``)."""
    Y, P = np.atleast_2d(Y.T).T, np.atleast_2d(P.T).T
    ss = ((Y - Y.mean(0)) ** 2).sum(0)
    return 1.0 - ((Y - P) ** 2).sum(0) / np.maximum(ss, 1e-12)


def ridge_path(X_fit: np.ndarray, Y_fit: np.ndarray, X_pred: np.ndarray, lambdas: Sequence[float]) -> list[np.ndarray]:
    """Ridge predictions of ``X_pred`` for each of ``lambdas``, fitted on ``(X_fit, Y_fit)``; one eigendecomposition.

    Standardised with the fitted rows' statistics, an unpenalised intercept; the primal
    (``D x D``) or dual (``n x n``) Gram matrix, whichever is smaller.
    """
    X_fit = np.asarray(X_fit, dtype=np.float64)
    X_pred = np.asarray(X_pred, dtype=np.float64)
    Y_fit = np.atleast_2d(np.asarray(Y_fit, dtype=np.float64).T).T
    mu, sd = X_fit.mean(0), X_fit.std(0) + 1e-6
    Z, Zp = (X_fit - mu) / sd, (X_pred - mu) / sd
    y0 = Y_fit.mean(0)
    Yc = Y_fit - y0
    n, D = Z.shape
    if n <= D:  # dual: alpha = (Z Z^T + lam)^-1 Y, prediction Zp Z^T alpha
        ev, U = np.linalg.eigh(Z @ Z.T)
        A, B = Zp @ (Z.T @ U), U.T @ Yc
    else:  # primal: w = (Z^T Z + lam)^-1 Z^T Y
        ev, U = np.linalg.eigh(Z.T @ Z)
        A, B = Zp @ U, U.T @ (Z.T @ Yc)
    ev = np.maximum(ev, 0.0)
    return [y0 + A @ (B / (ev + lam)[:, None]) for lam in lambdas]


def ridge_fit_predict(X_fit: np.ndarray, Y_fit: np.ndarray, X_pred: np.ndarray, lam: float) -> np.ndarray:
    """Ridge regression fitted on ``(X_fit, Y_fit)``, predicting ``X_pred`` (:func:`ridge_path` with one strength)."""
    return ridge_path(X_fit, Y_fit, X_pred, [lam])[0]


def _score(Y, P, kind):
    if kind == "regression":
        return float(np.mean(r2_scores(Y, P)))
    return float(np.mean(P.argmax(1) == Y.argmax(1)))


def fit_probe(X: np.ndarray, Y: np.ndarray, fit_idx: np.ndarray, test_idx: np.ndarray, kind: str = "regression",
              seed: int = 0, lambdas: Sequence[float] = LAMBDAS, shuffle_labels: bool = False) -> dict:
    """A ridge probe of ``Y`` from ``X``, its strength chosen on a quarter of ``fit_idx``, scored on ``test_idx``.

    ``kind``: ``regression`` (score: mean R^2 over ``Y``'s columns, also per column) or
    ``classification`` (``Y`` one-hot; score: accuracy of the argmax). ``shuffle_labels``: the
    fitted rows' labels permuted among themselves (the floor: no relation left to find).
    """
    if kind not in ("regression", "classification"):
        raise ValueError(f"kind must be 'regression' or 'classification', got {kind!r}")
    X, Y = np.asarray(X), np.atleast_2d(np.asarray(Y, dtype=np.float64).T).T
    rng = np.random.default_rng(seed)
    fit_idx, test_idx = np.asarray(fit_idx), np.asarray(test_idx)
    Yf = Y.copy()
    if shuffle_labels:
        Yf[fit_idx] = Y[rng.permutation(fit_idx)]
    perm = rng.permutation(fit_idx)
    val, inner = perm[:max(1, len(perm) // 4)], perm[max(1, len(perm) // 4):]
    preds = ridge_path(X[inner], Yf[inner], X[val], lambdas)
    scores = {float(lam): _score(Y[val], P, kind) for lam, P in zip(lambdas, preds)}
    lam = max(scores, key=scores.get)
    P = ridge_fit_predict(X[fit_idx], Yf[fit_idx], X[test_idx], lam)
    out = {"score": _score(Y[test_idx], P, kind), "lambda": lam, "fit": int(len(fit_idx)), "test": int(len(test_idx))}
    if kind == "regression":
        out["per_column"] = [float(x) for x in r2_scores(Y[test_idx], P)]
    return out


def split_states(n: int, test_fraction: float = 0.25, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A seeded split of ``n`` states: ``(fit, test)`` index arrays."""
    perm = np.random.default_rng(seed).permutation(n)
    k = max(1, int(round(n * test_fraction)))
    return np.sort(perm[k:]), np.sort(perm[:k])


def pose_labels(scene: SceneGraph) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 2)`` position (x, z in metres) and ``(N, 4)`` one-hot heading of every state."""
    pos = scene.poses[:, :2].astype(np.float64)
    return pos, np.eye(4)[np.asarray(scene.headings) % 4]


def pose_probe(feats: np.ndarray, scene: SceneGraph, seed: int = 0, shuffle_labels: bool = False,
               test_fraction: float = 0.25) -> dict:
    """Position R^2 (mean of x and z, and each) and heading accuracy (chance 0.25) on held-out states of one room."""
    pos, head = pose_labels(scene)
    fit, test = split_states(len(feats), test_fraction, seed)
    p = fit_probe(feats, pos, fit, test, "regression", seed, shuffle_labels=shuffle_labels)
    h = fit_probe(feats, head, fit, test, "classification", seed, shuffle_labels=shuffle_labels)
    return {"position_r2": p["score"], "x_r2": p["per_column"][0], "z_r2": p["per_column"][1],
            "heading_accuracy": h["score"], "states": int(len(feats)), "test_states": int(len(test))}


PAIR_MAPS = ("concat", "concat+product")


def _pair_features(fs: np.ndarray, ft: np.ndarray, pair: str) -> np.ndarray:
    if pair == "concat":
        return np.concatenate([fs, ft], 1)
    if pair == "concat+product":
        return np.concatenate([fs, ft, fs * ft], 1)
    raise ValueError(f"pair must be one of {', '.join(PAIR_MAPS)}, got {pair!r}")


def distance_pairs(feats: np.ndarray, scene: SceneGraph, targets: Sequence[int], states: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (state, target) pair of ``states`` (default all) and ``targets`` with a path: ``(s, t, d, room-local rows)``.

    ``d = scene.distances[s, t]``: the actions of a shortest path from ``s`` to ``t``.
    """
    states = np.arange(scene.num_states) if states is None else np.asarray(states)
    s = np.repeat(states, len(targets))
    t = np.tile(np.asarray(targets, dtype=np.int64), len(states))
    d = scene.distances[s, t].astype(np.float64)
    ok = d >= 0
    return s[ok], t[ok], d[ok], np.flatnonzero(ok)


_AXES: dict = {}


def principal_axes(F: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The mean ``(D,)`` and the top ``k`` principal axes ``(D, k)`` of the rows of ``F`` (memoised on its bytes)."""
    import hashlib

    key = (hashlib.sha1(np.ascontiguousarray(F).tobytes()).hexdigest(), F.shape, k)
    if key not in _AXES:
        mu = F.mean(0)
        Fc = F - mu
        _, U = np.linalg.eigh(Fc.T @ Fc)  # ascending variance
        if len(_AXES) >= 4:
            _AXES.clear()
        _AXES[key] = (mu, U[:, ::-1][:, :k].copy())
    return _AXES[key]


def distance_probe(feats: Sequence[np.ndarray], scenes: Sequence[SceneGraph], targets: Sequence[Sequence[int]],
                   pair: str = "concat", seed: int = 0, shuffle_labels: bool = False, test_fraction: float = 0.25,
                   test_rooms: tuple | None = None, components: int | None = 256) -> dict:
    """R^2 of the shortest-path distance from a state to a target, from the pair's features, on unseen states.

    ``feats``, ``scenes``, ``targets``: one entry per room (the room's features, graph and
    targets). All rooms' pairs are fitted together; the test pairs are those of held-out states
    (a ``test_fraction`` of each room's states, every target), or with ``test_rooms = (feats,
    scenes, targets)`` every pair of those rooms (none fitted on). Also reports the R^2 of the
    best guess from the target alone (each target's mean distance over the fitted states) as a
    reference: what knowing only which target it is gives.

    ``components``: the features are first projected on their top principal components (fitted
    on the fitted states' features, no labels), which keeps the pair features small
    (``2k`` or ``3k`` columns) and the fit fast; ``None`` keeps the raw features.
    """
    X, Y, fit_rows, test_rows, tgt_key = [], [], [], [], []
    offset = 0
    splits = [split_states(sc.num_states, test_fraction, seed + k) if test_rooms is None
              else (np.arange(sc.num_states), None) for k, sc in enumerate(scenes)]
    feats = [np.asarray(f, dtype=np.float64) for f in feats]
    extra = [] if test_rooms is None else [np.asarray(f, dtype=np.float64) for f in test_rooms[0]]
    if components is not None:
        mu, V = principal_axes(np.concatenate([f[fit] for f, (fit, _) in zip(feats, splits)]), components)
        feats = [(f - mu) @ V for f in feats]
        extra = [(f - mu) @ V for f in extra]

    def add(f, sc, tg, room, fit_states, test_states):
        nonlocal offset
        for part, st in (("fit", fit_states), ("test", test_states)):
            if st is None or len(st) == 0:
                continue
            s, t, d, _ = distance_pairs(f, sc, tg, st)
            X.append(_pair_features(f[s], f[t], pair))
            Y.append(d)
            tgt_key.extend(f"{room}:{x}" for x in t)
            rows = offset + np.arange(len(d))
            (fit_rows if part == "fit" else test_rows).append(rows)
            offset += len(d)

    for (f, sc, tg), (fit, test) in zip(zip(feats, scenes, targets), splits):
        add(f, sc, tg, sc.name, fit, test)
    if test_rooms is not None:
        for f, sc, tg in zip(extra, test_rooms[1], test_rooms[2]):
            add(f, sc, tg, sc.name, None, np.arange(sc.num_states))
    X, Y = np.concatenate(X), np.concatenate(Y)
    fit_idx, test_idx = np.concatenate(fit_rows), np.concatenate(test_rows)
    r = fit_probe(X, Y, fit_idx, test_idx, "regression", seed, shuffle_labels=shuffle_labels)
    keys = np.asarray(tgt_key)
    means = {k: Y[fit_idx][keys[fit_idx] == k].mean() for k in np.unique(keys[fit_idx])}
    overall = Y[fit_idx].mean()
    guess = np.array([means.get(k, overall) for k in keys[test_idx]])
    return {"distance_r2": r["score"], "target_only_r2": float(r2_scores(Y[test_idx], guess)[0]), "lambda": r["lambda"],
            "pairs_fit": r["fit"], "pairs_test": r["test"], "pair": pair, "components": components,
            "mean_distance": float(Y.mean()), "std_distance": float(Y.std())}


def random_backbone_features(scene: SceneGraph, backbone: str = "efficientnet-lite0", seed: int = 0,
                             batch_size: int = 64) -> np.ndarray:
    """``(N, D)``: ``scene``'s views through the backbone's architecture with random (untrained) weights, eval mode."""
    import torch

    from ..features import preprocess

    if backbone != "efficientnet-lite0":
        raise ValueError("the random-weights floor is built for efficientnet-lite0 only")
    from efficientnet_lite_pytorch import EfficientNet

    torch.manual_seed(seed)
    net = EfficientNet.from_name("efficientnet-lite0").eval().requires_grad_(False)
    obs = scene.observations
    out = []
    with torch.inference_mode():
        for i in range(0, len(obs), batch_size):
            out.append(net.extract_features(preprocess(obs[i:i + batch_size], backbone)).mean((2, 3)).numpy())
    return np.concatenate(out).astype(np.float32)


def pixel_features(scene: SceneGraph, size: int = 21) -> np.ndarray:
    """``(N, size*size*3)``: each view averaged down to ``size x size`` pixels (84 must be a multiple of ``size``)."""
    obs = np.asarray(scene.observations, dtype=np.float32)
    N, H, W, C = obs.shape
    if H % size or W % size:
        raise ValueError(f"views of {H}x{W} cannot be averaged down to {size}x{size}")
    return obs.reshape(N, size, H // size, size, W // size, C).mean((2, 4)).reshape(N, -1) / 255.0


def probe_report(rooms: Sequence[str], test_rooms: Sequence[str] | None = None, backbone: str = "efficientnet-lite0",
                 num_goals: int = 5, goal_seed: int = 0, seed: int = 0,
                 kinds: Sequence[str] = ("pretrained", "random-init", "pixels")) -> dict:
    """Pose and distance probes of several feature kinds, each with its shuffled-label floor; a JSON-able dict.

    ``rooms`` and ``test_rooms``: room names (:func:`~.train.load_room`); the distance probe's
    targets are each room's :func:`~.train.room_goals`. ``kinds``: ``pretrained``
    (:func:`mgvn.features.scene_features`), ``random-init`` (:func:`random_backbone_features`),
    ``pixels`` (:func:`pixel_features`).
    """
    from ..features import scene_features
    from . import train as gtrain

    def load(names):
        scs = [gtrain.load_room(n) for n in names]
        return scs, [gtrain.room_goals(s, num_goals, goal_seed) for s in scs]

    scenes, goals = load(rooms)
    tscenes, tgoals = load(test_rooms) if test_rooms else ([], [])
    makers = {"pretrained": lambda s: scene_features(s, backbone),
              "random-init": lambda s: random_backbone_features(s, backbone, seed),
              "pixels": pixel_features}
    out = {"rooms": list(rooms), "test_rooms": list(test_rooms or []), "backbone": backbone, "num_goals": num_goals,
           "goal_seed": goal_seed, "seed": seed, "features": {}}
    for kind in kinds:
        feats = [np.asarray(makers[kind](s), dtype=np.float32) for s in scenes]
        tfeats = [np.asarray(makers[kind](s), dtype=np.float32) for s in tscenes]
        res = {}
        for shuffled in (False, True):
            tag = "shuffled_labels" if shuffled else "labels"
            pose = {s.name: pose_probe(f, s, seed, shuffle_labels=shuffled) for f, s in zip(feats + tfeats,
                                                                                             scenes + tscenes)}
            r = {"pose": {"per_room": pose,
                          **{k: float(np.mean([p[k] for p in pose.values()]))
                             for k in ("position_r2", "x_r2", "z_r2", "heading_accuracy")}}}
            for pair in PAIR_MAPS:
                r[f"distance_{pair}"] = distance_probe(feats, scenes, goals, pair, seed, shuffle_labels=shuffled)
                if tscenes:
                    r[f"distance_{pair}_unseen_rooms"] = distance_probe(feats, scenes, goals, pair, seed,
                                                                        shuffle_labels=shuffled,
                                                                        test_rooms=(tfeats, tscenes, tgoals))
            res[tag] = r
        res["dim"] = int(feats[0].shape[1])
        out["features"][kind] = res
    return out
