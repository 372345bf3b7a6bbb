"""JSON views of a job: :class:`JobOut` and :class:`ArmsOut` from a stored row and an
anytime answer.

The anytime answer of a running job is its coordinator's latest
:class:`~graspbandit.service.coordinator.Answer` as :func:`answer_fields`
(what the store keeps in the row's ``snapshot`` column); a stopped job's is
the stored one. The per-arm table (``mean``, ``lower``, ``upper``, ``pulls``, ``active``,
``positives``, ``fc_pulls``: lists of K) comes from the live policy, the stored result,
the checkpoint, or, before the first batch, the prior (:func:`prior_arms`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from graspbandit.api import ArmOut, ArmsOut, JobOut
from graspbandit.service.coordinator import Answer, ArmSummary
from graspbandit.service.policies import arm_table
from graspbandit.service.policies.stats import force_closure
from graspbandit.service.store import JobRow

__all__ = [
    "answer_fields",
    "arms_out",
    "arms_table",
    "checkpoint_arms",
    "job_out",
    "prior_arms",
]


def _fc_fields(positives: int, fc_pulls: int) -> dict[str, Any]:
    p, ci = force_closure(int(positives), int(fc_pulls))
    return {"p_force_closure": p, "p_force_closure_ci": None if ci is None else list(ci)}


def _arm(a: ArmSummary, plans: list[np.ndarray] | None, active: bool = True) -> dict[str, Any]:
    return {
        "index": a.arm,
        "mean": a.mean,
        "ci": [a.lower, a.upper],
        "pulls": a.pulls,
        "active": active,
        **_fc_fields(a.positives, a.fc_pulls),
        "lines": None if plans is None else plans[a.arm].tolist(),
    }


def answer_fields(
    snap: Answer, plans: list[np.ndarray] | None, active: np.ndarray | None = None
) -> dict[str, Any]:
    """The anytime part of a :class:`JobOut` from a coordinator's answer.

    ``plans``: the job's K grasp plans (each arm's ``lines``), or None;
    ``active``: bool array (K,) of the arms still in play (None: all).
    """

    def is_active(i: int) -> bool:
        return True if active is None else bool(active[i])

    return {
        "samples": snap.samples,
        "elapsed_s": snap.elapsed_s,
        "best": _arm(snap.recommendation, plans, is_active(snap.recommendation.arm)),
        "active": snap.active,
        "top": [_arm(a, plans, is_active(a.arm)) for a in snap.top_k],
        "stop_reason": None if snap.stop_reason is None else snap.stop_reason.value,
        "error": snap.error,
        "batches": snap.batches,
        "retries": snap.retries,
    }


def job_out(row: JobRow, answer: dict[str, Any] | None = None) -> JobOut:
    """A job as the API returns it: ``row``'s fields with ``answer`` (default: the row's
    stored anytime answer); the answer's error, else the row's."""
    fields: dict[str, Any] = dict((row.snapshot or {}) if answer is None else answer)
    return JobOut(
        id=row.id,
        status=row.status,
        settings=row.settings,
        shape_id=row.shape_id,
        created_at=row.created_at,
        updated_at=row.updated_at,
        started_at=row.started_at,
        finished_at=row.finished_at,
        error=fields.pop("error", None) or row.error,
        **fields,
    )


def arms_table(policy: Any) -> dict[str, list[Any]]:
    """The per-arm table of a live policy."""
    return policy.arm_table()


def checkpoint_arms(checkpoint: dict[str, Any]) -> dict[str, list[Any]]:
    """The per-arm table of a job's stored checkpoint (its policy's state, any version)."""
    return arm_table(checkpoint["policy"])


def prior_arms(settings: dict[str, Any]) -> dict[str, list[Any]]:
    """The per-arm table before any pull: no information, intervals [0, reward bound]."""
    k = int(settings["num_grasps"])
    b = float(settings["reward_bound"])
    return {
        "mean": [0.0] * k,
        "lower": [0.0] * k,
        "upper": [b] * k,
        "pulls": [0] * k,
        "active": [True] * k,
        "positives": [0] * k,
        "fc_pulls": [0] * k,
    }


def arms_out(
    row: JobRow,
    table: dict[str, list[Any]],
    samples: int,
    plans: list[np.ndarray] | None = None,
) -> ArmsOut:
    """Every arm of the job of ``row`` from its per-arm ``table``; each arm's ``lines``
    from ``plans`` (None: left out)."""
    k = len(table["pulls"])
    zeros = [0] * k  # a table from before #15: P(force closure) unknown
    arms = [
        ArmOut(
            index=i,
            mean=m,
            ci=(lo, hi),
            pulls=n,
            active=a,
            **_fc_fields(pos, fc),
            lines=None if plans is None else plans[i].tolist(),
        )
        for i, (m, lo, hi, n, a, pos, fc) in enumerate(
            zip(
                table["mean"],
                table["lower"],
                table["upper"],
                table["pulls"],
                table["active"],
                table.get("positives", zeros),
                table.get("fc_pulls", zeros),
                strict=True,
            )
        )
    ]
    return ArmsOut(job_id=row.id, arms=arms, status=row.status, samples=samples)
