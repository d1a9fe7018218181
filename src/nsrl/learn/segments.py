"""The teacher's traces cut into segments: the data the student imitates (thesis §5.5.3).

Each teacher trace τ_k is replayed at the base step (:func:`nsrl.learn.loopfree.replay_plan`)
and cut into its segments (k, i): the constant action H_{k,i}, the duration T_{k,i} in base
steps, and the features the student's guards will read. A guard leaving segment (k, i)'s
mode is evaluated on the states after each of its T steps: it must stay negative on the first
T − 1 and fire on the last, which is the state where the next segment starts. After the
segment, its action is held for ``extension`` more steps so that a guard that fires too late
can be priced (reference §2.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SegmentData:
    """All segments of all teachers, padded to a common window length ``L``.

    Arrays are NumPy; N = number of segments over all teachers.
    """

    actions: np.ndarray  # (N, A) H_{k,i}
    steps: np.ndarray  # (N,) T_{k,i} ≥ 1, base steps
    window: np.ndarray  # (N, L, F) features after steps 1 … T, then the extension, padded
    window_valid: np.ndarray  # (N, L) bool
    teacher: np.ndarray  # (N,) index k
    position: np.ndarray  # (N,) index i within the teacher's trace
    next_index: np.ndarray  # (N,) index of segment (k, i+1), or -1 when the trace ends there
    first_features: np.ndarray  # (K, F) features at each teacher's initial state
    first_index: np.ndarray  # (K,) index of each teacher's first segment (-1 if none)
    teacher_weight: np.ndarray  # (K,) w_k = exp(−10·(c_k − min c))
    teacher_cost: np.ndarray  # (K,) c_k = safety + goal error at the base step

    @property
    def num_segments(self) -> int:
        return int(self.actions.shape[0])

    @property
    def segment_weight(self) -> np.ndarray:
        return self.teacher_weight[self.teacher]


def collect_segments(actions: np.ndarray, seg_steps: np.ndarray, seg_start: np.ndarray,
                     features: np.ndarray, ext_features: np.ndarray, cost: np.ndarray,
                     weight_temperature: float = 10.0) -> SegmentData:
    """Build :class:`SegmentData` from K replayed plans.

    ``actions`` (K, S, A), ``seg_steps``/``seg_start`` (K, S), ``features`` (K, H+1, F),
    ``ext_features`` (K, S, E, F), ``cost`` (K,) each teacher's task cost; w_k = exp(−10·(c_k − min c)) (reference §2.1).
    """
    k_count, s_count, _ = actions.shape
    extension = ext_features.shape[2]
    length = int(seg_steps.max(initial=1)) + extension
    n_feat = features.shape[-1]
    rows: list[tuple[int, int]] = [(k, i) for k in range(k_count) for i in range(s_count) if seg_steps[k, i] > 0]
    n = len(rows)
    window = np.zeros((n, length, n_feat), dtype=np.float64)
    valid = np.zeros((n, length), dtype=bool)
    index_of = {}
    for row, (k, i) in enumerate(rows):
        index_of[(k, i)] = row
        t, start = int(seg_steps[k, i]), int(seg_start[k, i])
        window[row, :t] = features[k, start + 1:start + t + 1]
        window[row, t:t + extension] = ext_features[k, i]
        valid[row, :t + extension] = True
    next_index = np.full(n, -1)
    first_index = np.full(k_count, -1)
    for row, (k, i) in enumerate(rows):
        later = [j for j in range(i + 1, s_count) if (k, j) in index_of]
        next_index[row] = index_of[(k, later[0])] if later else -1
        if first_index[k] < 0:
            first_index[k] = row
    weights = np.exp(-weight_temperature * (cost - cost.min()))
    return SegmentData(
        actions=np.array([actions[k, i] for k, i in rows]).reshape(n, -1),
        steps=np.array([seg_steps[k, i] for k, i in rows], dtype=np.int64),
        window=window, window_valid=valid,
        teacher=np.array([k for k, _ in rows], dtype=np.int64),
        position=np.array([i for _, i in rows], dtype=np.int64),
        next_index=next_index, first_features=features[:, 0, :].astype(np.float64),
        first_index=first_index, teacher_weight=weights, teacher_cost=cost,
    )
