"""The records agents and the target write, shared by the simulator and the emulator.

An ideal run and an emulated run write the same files with the same records,
so one loader, one exporter and one analysis serve both.

``logs/agent-<i>.jsonl``, one ``tick`` record per control tick::

    {"kind": "tick", "t": sim time, "k": tick index, "p": position after the
     tick's input was chosen (the pose at t), "u", "u1", "u2", "u3", "ut",
     "ud" (disturbance), "phi": own phi^alpha, "plane": alpha^T p_it,
     "radial": ||P_alpha p_it||, "V1", "V2", "V3", "nbrs": neighbour ids used,
     "pseudo": ||phi_i - phi_j|| per neighbour, "gamma": gamma_ij per neighbour,
     "violation": neighbour ids inside the barrier, "saturated": neighbour ids
     whose repulsion the guard saturated, "on_axis", "limited",
     "tp": target position used, "late": how late the tick ran in sim s}

``logs/target.jsonl``, one ``state`` record per publication::

    {"kind": "state", "t", "p", "v", "seq"}

Other records (``event``, ``msg``, ...) are described where they are written.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from swarm.law import LawOutput
from swarm.logfile import finite


def tick_record(
    t: float,
    k: int,
    p: np.ndarray,
    out: LawOutput,
    row: int,
    nbr_ids: Sequence[int],
    *,
    disturbance: np.ndarray,
    target_p: np.ndarray,
    late: float = 0.0,
) -> dict[str, Any]:
    """One agent's tick record from row ``row`` of a law evaluation.

    ``nbr_ids`` names the agents in the neighbour slots that were in use, in
    slot order (so ``out.pseudo[row, :len(nbr_ids)]`` lines up with it when the
    caller packs neighbours first, as both callers do).
    """
    m = len(nbr_ids)
    ids = [int(j) for j in nbr_ids]
    return {
        "kind": "tick",
        "t": float(t),
        "k": int(k),
        "p": finite(p),
        "u": finite(out.u[row]),
        "u1": finite(out.u1[row]),
        "u2": finite(out.u2[row]),
        "u3": finite(out.u3[row]),
        "ut": finite(out.ut[row]),
        "ud": finite(disturbance),
        "phi": finite(out.phi[row]),
        "plane": float(out.plane_error[row]),
        "radial": float(out.radial[row]),
        "V1": float(out.V1[row]),
        "V2": float(out.V2[row]),
        "V3": float(out.V3[row]),
        "nbrs": ids,
        "pseudo": finite(out.pseudo[row, :m]),
        "gamma": finite(out.gamma[row, :m]),
        "violation": [j for j, v in zip(ids, out.violation[row, :m]) if v],
        "saturated": [j for j, v in zip(ids, out.saturated[row, :m]) if v],
        "on_axis": bool(out.on_axis[row]),
        "limited": bool(out.limited[row]),
        "tp": finite(target_p),
        "late": float(late),
    }


def target_record(t: float, p: np.ndarray, v: np.ndarray, seq: int) -> dict[str, Any]:
    return {"kind": "state", "t": float(t), "p": finite(p), "v": finite(v), "seq": int(seq)}
