"""How well the learned skill space aligns embodiments, measured against ground-truth sub-tasks.

- NMI between prototype ids and sub-task labels: do prototypes mean sub-tasks?
- Distribution similarity per sub-task: do human and robot frames of the same sub-task use the
  same prototypes (1 - Jensen-Shannon distance, log base 2: 1 = identical histograms, 0 = disjoint)?
- Cross-embodiment retrieval: does a human frame's nearest robot frame (cosine on z) do the same
  sub-task? Reported beside its chance level.

Labels are integers; a negative label marks a frame without a known sub-task and is left out.
"""

from __future__ import annotations

import numpy as np


def _entropy(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum())


def normalized_mutual_information(a: np.ndarray, b: np.ndarray) -> float:
    """MI(a; b) / mean(H(a), H(b)): 1 when one labelling is a relabelling of the other, ~0 when independent."""
    _, a_ids = np.unique(a, return_inverse=True)
    _, b_ids = np.unique(b, return_inverse=True)
    joint = np.zeros((a_ids.max() + 1, b_ids.max() + 1))
    np.add.at(joint, (a_ids, b_ids), 1)
    h_a, h_b = _entropy(joint.sum(1)), _entropy(joint.sum(0))
    if h_a + h_b == 0:  # both constant: trivially the same partition
        return 1.0
    mutual = h_a + h_b - _entropy(joint.ravel())
    return float(max(mutual, 0.0) / ((h_a + h_b) / 2))


def distribution_similarity(p: np.ndarray, q: np.ndarray) -> float:
    """1 - Jensen-Shannon distance (log base 2) between two histograms, in [0, 1]."""
    p = np.asarray(p, dtype=float) / np.sum(p)
    q = np.asarray(q, dtype=float) / np.sum(q)
    m = (p + q) / 2

    def kl_to_m(x: np.ndarray) -> float:
        nonzero = x > 0
        return float((x[nonzero] * np.log2(x[nonzero] / m[nonzero])).sum())

    divergence = (kl_to_m(p) + kl_to_m(q)) / 2
    return float(1.0 - np.sqrt(max(divergence, 0.0)))


def retrieval_top1(
    z_query: np.ndarray,
    labels_query: np.ndarray,
    z_ref: np.ndarray,
    labels_ref: np.ndarray,
    block: int = 1024,
) -> float:
    """Share of queries whose cosine nearest neighbour among the references has the same label."""
    query = z_query / np.linalg.norm(z_query, axis=1, keepdims=True).clip(1e-12)
    ref = z_ref / np.linalg.norm(z_ref, axis=1, keepdims=True).clip(1e-12)
    nearest = np.concatenate([(query[i : i + block] @ ref.T).argmax(1) for i in range(0, len(query), block)])
    return float(np.mean(labels_ref[nearest] == labels_query))


def retrieval_chance(labels_query: np.ndarray, labels_ref: np.ndarray) -> float:
    """Top-1 of a random reference: sum over labels of p_query(label) * p_ref(label)."""
    labels = np.union1d(labels_query, labels_ref)
    p_query = np.array([np.mean(labels_query == label) for label in labels])
    p_ref = np.array([np.mean(labels_ref == label) for label in labels])
    return float(p_query @ p_ref)


def alignment_metrics(
    prototype_ids: np.ndarray, z: np.ndarray, labels: np.ndarray, embodiment: np.ndarray
) -> dict[str, float]:
    """All metrics for per-frame prototype ids (N,), z (N, D), sub-task labels (N,), embodiment names (N,).

    Exactly two embodiments are expected. Keys: nmi, nmi/<embodiment>, distribution_similarity
    (mean over sub-tasks both embodiments show), distribution_similarity/<label>,
    retrieval/<a>_to_<b> and retrieval_chance/<a>_to_<b> in both directions, shared_prototypes
    (share of the prototypes in use that both embodiments use). A metric needing labels that an
    embodiment lacks (unlabelled videos) is left out; `skipped_label_metrics` says which and why.
    """
    prototype_ids, labels, embodiment = np.asarray(prototype_ids), np.asarray(labels), np.asarray(embodiment)
    names = list(np.unique(embodiment))
    if len(names) != 2:
        raise ValueError(f"alignment needs exactly two embodiments, got {names}")
    known = labels >= 0
    side = {name: embodiment == name for name in names}
    used = [set(np.unique(prototype_ids[side[name]])) for name in names]
    metrics = {"shared_prototypes": len(used[0] & used[1]) / max(len(used[0] | used[1]), 1)}
    if known.any():
        metrics["nmi"] = normalized_mutual_information(prototype_ids[known], labels[known])
    for name in names:
        frames = known & side[name]
        if frames.any():
            metrics[f"nmi/{name}"] = normalized_mutual_information(prototype_ids[frames], labels[frames])

    first, second = (side[name] & known for name in names)
    if not (first.any() and second.any()):
        return metrics
    bins = prototype_ids.max() + 1
    similarities = []
    for label in np.intersect1d(labels[first], labels[second]):
        of_label = labels == label
        histograms = [
            np.bincount(prototype_ids[frames & of_label], minlength=bins) for frames in (first, second)
        ]
        similarities.append(distribution_similarity(*histograms))
        metrics[f"distribution_similarity/{label}"] = similarities[-1]
    metrics["distribution_similarity"] = float(np.mean(similarities)) if similarities else float("nan")

    for (a, query), (b, ref) in [
        ((names[0], first), (names[1], second)),
        ((names[1], second), (names[0], first)),
    ]:
        metrics[f"retrieval/{a}_to_{b}"] = retrieval_top1(z[query], labels[query], z[ref], labels[ref])
        metrics[f"retrieval_chance/{a}_to_{b}"] = retrieval_chance(labels[query], labels[ref])
    return metrics


def skipped_label_metrics(labels: np.ndarray, embodiment: np.ndarray) -> dict[str, str]:
    """The label metrics `alignment_metrics` cannot compute on these frames, each with the reason."""
    labels, embodiment = np.asarray(labels), np.asarray(embodiment)
    unlabelled = [name for name in np.unique(embodiment) if not (labels[embodiment == name] >= 0).any()]
    skipped = {}
    for name in unlabelled:
        skipped[f"nmi/{name}"] = f"no {name} frame has a known sub-task"
    if unlabelled:
        reason = f"needs sub-task labels on both embodiments; {', '.join(unlabelled)} has none"
        skipped |= {"distribution_similarity": reason, "retrieval": reason}
    if len(unlabelled) == len(np.unique(embodiment)):
        skipped["nmi"] = "no frame has a known sub-task"
    return skipped
