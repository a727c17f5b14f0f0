"""The CSV logs of a run (losses.csv, validation.csv), written with each checkpoint."""

from __future__ import annotations

import csv
from pathlib import Path

from pamae.models.methods import TERMS
from pamae.training.validation import summary_rows


class CsvLog:
    """A CSV log whose rows are buffered and written with each checkpoint, so the file never
    runs ahead of the checkpoint a resume starts from; a resume keeps the rows with step below
    `keep_below`."""

    def __init__(self, path: Path, columns: list[str], keep_below: int):
        self.path = path
        self.columns = columns
        self.rows: list[dict] = []
        kept = []
        if keep_below > 0 and path.exists():
            with path.open() as f:
                kept = [row for row in csv.DictReader(f) if int(row["step"]) < keep_below]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(kept)

    def flush(self) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.columns).writerows(self.rows)
        self.rows = []


class LossLog(CsvLog):
    """OUT/losses.csv: the total, each loss term and its weight, every log_every steps; `extra`
    names a backbone's own terms (a grounded backbone's "ground"), logged after the others."""

    def __init__(self, path: Path, resume_step: int, extra: tuple[str, ...] = ()):
        columns = ["step", "lr", "loss", *TERMS, *(f"w_{t}" for t in TERMS[1:]), *extra]
        super().__init__(path, columns, resume_step)

    def add(self, step: int, lr: float, loss: float, terms: dict, weights: dict) -> None:
        row = {"step": step, "lr": f"{lr:.6g}", "loss": f"{loss:.6g}"}
        row.update({t: f"{v.item():.6g}" for t, v in terms.items()})
        row.update({f"w_{t}": f"{w:.6g}" for t, w in weights.items()})
        self.rows.append(row)


class ValidationLog(CsvLog):
    """OUT/validation.csv: held-out val_fm per task after `step` training steps (0 = the start).
    A resume from step S keeps the rows up to S (the row at S was written with its checkpoint)."""

    def __init__(self, path: Path, resume_step: int):
        super().__init__(path, ["step", "task", "val_fm", "frames"], resume_step + 1 if resume_step else 0)

    def add(self, step: int, table) -> None:
        for row in summary_rows(step, table):
            self.rows.append({**row, "val_fm": f"{row['val_fm']:.6g}"})
