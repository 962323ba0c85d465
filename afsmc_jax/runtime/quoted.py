"""Numbers a report derives and prints, recorded beside it: a report's sentences hold only numbers of its data.

A report generator formats the numbers it computes for its text (a ratio of two table entries, a predicted offset,
the sample size that would resolve an interval) through one :class:`Quoted`; it writes the record as
``quoted.json`` beside the report, each number under the name of what it is. ``tools/report_numbers.py`` (and its
test) then checks every number of a REPORT.md against the data files of its directory, quoted.json included::

    q = Quoted()
    text = f"SMC-sign's total variation is {q('tv_ratio_smc_sign_to_afsmc', r, '.2g')}x the AFSMC's"
    q.write(out_dir)
"""

from __future__ import annotations

import json
import math
import os


class Quoted:
    """Formats numbers for a report's text and remembers each under a name (the same name twice: the same value)."""

    def __init__(self) -> None:
        self.record: dict[str, float | None] = {}

    def __call__(self, name: str, value, spec: str = ".3g") -> str:
        v = float(value)
        old = self.record.get(name, v)
        if not (old == v or (old is not None and math.isnan(old) and math.isnan(v))):
            raise ValueError(f"quoted number {name!r} printed as {old!r} and as {v!r}")
        self.record[name] = v if math.isfinite(v) else None
        return format(v, spec)

    def write(self, directory: str, name: str = "quoted.json") -> str:
        path = os.path.join(directory, name)
        with open(path, "w") as fh:
            json.dump({"quoted": self.record}, fh, indent=1, sort_keys=True)
        return path
