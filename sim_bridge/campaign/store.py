"""``results.parquet``: one row per flight and controller, kept as flights finish.

Every finished row is appended at once to ``results.journal`` (JSON lines, flushed
each time, so a killed campaign keeps every row it finished), and the Parquet file is
rewritten from all rows, sorted by sample, controller and reference, at most every
couple of seconds and at the end (written to a temporary file and renamed: it is
always a whole Parquet file). A finished campaign removes its journal. Resuming reads
both and runs only the flights that are in neither.

The file's metadata (``twinlift.campaign``, JSON) records what made it: the campaign's
and the mission's texts, the seed, the duration and TwinLift's version; resuming
with another campaign or seed is refused.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from sim_bridge.campaign.flight import METRIC_COLUMNS, key_of, parameter_columns
from sim_bridge.campaign.spec import Campaign, CampaignError

__all__ = ["META_KEY", "ResultStore", "read_results", "schema_of"]

META_KEY = b"twinlift.campaign"
RESULTS = "results.parquet"
JOURNAL = "results.journal"
FLUSH_S = 2.0


def schema_of(campaign: Campaign, meta: dict[str, Any]) -> pa.Schema:
    """The columns of a campaign's rows, in order, with the file's metadata."""
    fields: list[pa.Field] = [
        pa.field("sample", pa.int64()),
        pa.field("controller", pa.string()),
        pa.field("reference", pa.string()),
        pa.field("seed", pa.int64()),
        pa.field("flight_seed", pa.int64()),
    ]
    for p in campaign.parameters:
        sample = p.dist.extremes()[0]
        for name, value in parameter_columns(p.name, sample).items():
            kind = pa.string() if isinstance(value, str) else pa.float64()
            fields.append(pa.field(name, kind))
    fields += [pa.field(m, pa.float64()) for m in METRIC_COLUMNS]
    fields += [
        pa.field("outcome", pa.string()),
        pa.field("outcome_t_s", pa.float64()),
        pa.field("cause", pa.string()),
        pa.field("warnings", pa.string()),
        pa.field("wall_s", pa.float64()),
    ]
    return pa.schema(fields, metadata={META_KEY: json.dumps(meta, sort_keys=True).encode()})


def campaign_meta(campaign: Campaign, seed: int) -> dict[str, Any]:
    """What identifies a campaign's results: the texts (hashed), the seed, the duration."""
    from importlib.metadata import version

    def digest(text: str) -> str:
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    return {
        "name": campaign.name,
        "campaign_sha": digest(campaign.text),
        "mission_sha": digest(campaign.mission_text),
        "seed": seed,
        "duration_s": campaign.duration_s,
        "twinlift": version("twinlift"),
        "campaign": campaign.text,
        "mission": campaign.mission_text,
    }


_IDENTITY = ("campaign_sha", "mission_sha", "seed", "duration_s")


def _clean(row: dict[str, Any]) -> dict[str, Any]:
    return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in row.items()}


def read_results(path: str | os.PathLike[str]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The rows of a ``results.parquet`` and its ``twinlift.campaign`` metadata."""
    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    info = json.loads(meta[META_KEY]) if META_KEY in meta else {}
    return table.to_pylist(), info


class ResultStore:
    """The rows of one campaign's output folder (module docstring).

    Parameters
    ----------
    out
        The folder (made if missing).
    campaign, seed
        What the rows belong to.
    resume
        Continue the rows already there; without it a folder holding results is refused.
    """

    def __init__(self, out: Path, campaign: Campaign, seed: int, *, resume: bool) -> None:
        self.out = out
        self.path = out / RESULTS
        self.journal_path = out / JOURNAL
        self.meta = campaign_meta(campaign, seed)
        self.schema = schema_of(campaign, self.meta)
        order = {c: i for i, c in enumerate(campaign.controllers)}
        self._order = order
        self.rows: dict[tuple[int, str, str], dict[str, Any]] = {}
        there = self.path.exists() or self.journal_path.exists()
        if there and not resume:
            raise CampaignError(
                "--out",
                f"{out} holds a campaign's results already: --resume continues it, or choose "
                "another --out",
            )
        self._made = not out.exists()
        out.mkdir(parents=True, exist_ok=True)
        if there:
            self._load()
        self._journal: Any = None  # opened with the first row
        self._dirty = False
        self._last_flush = time.monotonic()

    def _load(self) -> None:
        if self.path.exists():
            try:
                rows, info = read_results(self.path)
            except (OSError, pa.ArrowException) as exc:
                raise CampaignError("--out", f"cannot read {self.path}: {exc}") from None
            self._check_identity(info, str(self.path))
            for r in rows:
                self.rows[key_of(r)] = r
        if self.journal_path.exists():
            with open(self.journal_path, encoding="utf-8") as f:
                for line in f:
                    try:
                        entry = json.loads(line)
                    except json.JSONDecodeError:
                        break  # the line a kill cut short
                    if "meta" in entry:
                        self._check_identity(entry["meta"], str(self.journal_path))
                        continue
                    self.rows[key_of(entry)] = entry

    def _check_identity(self, info: dict[str, Any], where: str) -> None:
        diff = [k for k in _IDENTITY if info.get(k) != self.meta[k]]
        if diff:
            what = ", ".join(f"{k} {info.get(k)!r} (now {self.meta[k]!r})" for k in diff)
            raise CampaignError(
                "--resume",
                f"{where} was made by another campaign or seed: {what}; use another --out",
            )

    def done(self) -> set[tuple[int, str, str]]:
        """The keys (sample, controller, reference) of the rows already there."""
        return set(self.rows)

    def add(self, row: dict[str, Any]) -> None:
        """Keep one finished row (journal at once, Parquet within :data:`FLUSH_S`)."""
        row = _clean(row)
        if self._journal is None:
            self._journal = open(self.journal_path, "a", encoding="utf-8")  # noqa: SIM115
        if self._journal.tell() == 0:
            self._journal.write(json.dumps({"meta": {k: self.meta[k] for k in _IDENTITY}}) + "\n")
        self._journal.write(json.dumps(row) + "\n")
        self._journal.flush()
        self.rows[key_of(row)] = row
        self._dirty = True
        if time.monotonic() - self._last_flush >= FLUSH_S:
            self.flush()

    def sorted_rows(self, samples: int | None = None) -> list[dict[str, Any]]:
        """Every row (of the first ``samples`` samples) by sample, controller, reference."""
        keys = sorted(self.rows, key=lambda k: (k[0], self._order.get(k[1], 99), k[2]))
        return [self.rows[k] for k in keys if samples is None or k[0] < samples]

    def table(self, rows: Sequence[dict[str, Any]] | None = None) -> pa.Table:
        rows = self.sorted_rows() if rows is None else rows
        names = self.schema.names
        return pa.Table.from_pylist([{n: r.get(n) for n in names} for r in rows], self.schema)

    def flush(self) -> None:
        """Rewrite ``results.parquet`` from every row (atomically)."""
        tmp = self.path.with_suffix(".parquet.tmp")
        pq.write_table(self.table(), tmp)
        os.replace(tmp, self.path)
        self._dirty = False
        self._last_flush = time.monotonic()

    def close(self, *, finished: bool) -> None:
        """Write the Parquet file; a ``finished`` campaign removes its journal.

        A run that kept no row and found none leaves nothing behind (not even ``out``).
        """
        if not self.rows and not finished:
            if self._journal is not None:
                self._journal.close()
                self.journal_path.unlink(missing_ok=True)
            if self._made:
                self.out.rmdir()
            return
        if self._dirty or not self.path.exists():
            self.flush()
        if self._journal is not None:
            self._journal.close()
        if finished:
            self.journal_path.unlink(missing_ok=True)
