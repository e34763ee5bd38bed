"""The label texts of the synthetic set and their features: SBERT text vectors
and the simulated VL features. L: label strings, D: VL feature dim (256).
"""

from __future__ import annotations

import hashlib

import numpy as np

from sga.data.synth.presets import (
    SynthConfig,
    make_config,
)
from sga.data.synth.render import VL_DIM, Features
from sga.data.synth.room import load_vocabulary
from sga.data.synth.scenes import make_rooms
from sga.data.text import embed_texts

# the label table (sga.data.text.TABLE) holds every string these presets draw
# with these seeds: make demo, the tests, the calibration and the GPU recipe
TABLE_PRESETS = ("tiny", "default")
TABLE_SEEDS = (0, 1, 2)


def table_strings() -> set[str]:
    """Every label string of :data:`TABLE_PRESETS` x :data:`TABLE_SEEDS`, and
    every name of the vocabulary without attribute words (the labels of any
    room that is not open-vocabulary)."""
    vocab = load_vocabulary()
    out = set(vocab.names) | set(vocab.extra_names)
    for raw, family in zip(vocab.raw, vocab.family, strict=True):
        out |= set(raw) | set(family)
    for preset in TABLE_PRESETS:
        for seed in TABLE_SEEDS:
            for room in make_rooms(make_config(preset), seed):
                out |= room.strings()
    return out


def label_features(strings: list[str], seed: int, cfg: SynthConfig) -> Features:
    """SBERT text vectors and VL label prototypes for every label string.

    A prototype mixes a fixed random projection of the label's SBERT vector
    (weight `vl_label_text`: close labels get close VL features) with a random
    direction seeded by the label text itself (stable across workers and runs).
    """
    text = embed_texts(strings) if strings else np.zeros((0, 384), np.float32)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 99]))
    # real GroundingDINO features are low rank (about 10 effective dimensions):
    # every random direction below is drawn through this decaying spectrum
    q, _ = np.linalg.qr(rng.standard_normal((VL_DIM, VL_DIM)))
    basis = q * np.exp(-np.arange(VL_DIM) / (2 * cfg.vl_rank))  # [D, D]
    M = rng.standard_normal((VL_DIM, text.shape[1])) / np.sqrt(text.shape[1])
    glob = rng.standard_normal(VL_DIM)
    glob /= np.linalg.norm(glob)
    proj = (text.astype(np.float64) @ M.T) @ basis.T
    proj /= np.linalg.norm(proj, axis=1, keepdims=True).clip(1e-12)
    own = [_string_vector(s, seed) for s in strings]
    own_v = np.stack([o[0] for o in own]) @ basis.T if own else proj
    own_v /= np.linalg.norm(own_v, axis=1, keepdims=True)
    a = cfg.vl_label_text
    proto = a * proj + np.sqrt(max(1 - a * a, 0.0)) * own_v
    proto /= np.linalg.norm(proto, axis=1, keepdims=True)
    weight = cfg.vl_label * np.exp(
        cfg.vl_label_spread
        * np.array([o[1] for o in own], dtype=np.float64).reshape(-1)
    )
    return Features(
        {s: i for i, s in enumerate(strings)},
        text,
        proto * weight[:, None],
        glob,
        basis,
    )


def _string_vector(s: str, seed: int) -> tuple[np.ndarray, float]:
    """A random vector `[D]` and a standard normal number fixed by a string."""
    h = hashlib.sha256(s.encode()).digest()
    key = [int.from_bytes(h[i : i + 4], "little") for i in range(0, 16, 4)]
    r = np.random.default_rng(np.random.SeedSequence([seed, 98, *key]))
    return r.standard_normal(VL_DIM), float(r.standard_normal())
