"""What the ablations write (``ablate`` on Grasp-v0, ``ablate-active`` on ActiveGrasp-v0): the
results JSON, rewritten as cells finish, the markdown table's lines and the PNG of the plot,
each file atomically (:mod:`ambigrasp.fileio`)."""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from ambigrasp.fileio import write_bytes_atomic, write_json_atomic

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

__all__ = ["table_lines", "write_png", "write_results"]

Row = TypeVar("Row")


def write_results(
    path: Path,
    env_id: str,
    cfg: DataclassInstance,
    rows: Sequence[Row],
    seconds: float,
    complete: bool,
    order: Callable[[Row], tuple[int, ...]],
) -> dict[str, Any]:
    """Write the results JSON ``{"env", "config", "complete", "elapsed_s", "results"}`` to
    ``path``: the config as a dict, the elapsed seconds to 0.1 s, the rows sorted by ``order``;
    ``complete`` is False while cells are still running (``--resume`` reruns what is missing).
    Returns what it wrote."""
    payload = {
        "env": env_id,
        "config": dataclasses.asdict(cfg),
        "complete": complete,
        "elapsed_s": round(seconds, 1),
        "results": sorted(rows, key=order),
    }
    write_json_atomic(path, payload)
    return payload


def table_lines(head: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    """A markdown table: the ``head`` row, its rule, one line per row of ``body``."""
    return [
        "| " + " | ".join(head) + " |",
        "|" + "|".join("---" for _ in head) + "|",
        *("| " + " | ".join(row) + " |" for row in body),
    ]


def write_png(fig: Any, path: Path, dpi: int = 110) -> None:
    """Save the matplotlib figure ``fig`` to ``path`` as PNG at ``dpi``, then close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
