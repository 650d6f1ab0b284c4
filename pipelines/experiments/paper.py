"""The published numbers of reference/003 (Heo-like MNN paper on the Doosan M0609), as typed data.

Transcribed from the text of the paper's Tables I–X and the text around Figs. 9–10. Every value is
the paper's (an average of three independently trained models where the paper says so); a value
the text does not give is None, never a guess. Rows are written below in the paper's own column
order as ``tool | method | DF | DD (ms) | FPn`` so they can be checked line by line against the
source (tests/experiments/test_experiment_paper.py does that against the reference text when it is present).

FPn in the paper is a *count*: per tool over 15 min of free motion, in the Total row over 60 min.
``DetectionRow.fpn_per_hour`` turns it into the per-hour figure this project reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = [
    "FIGURES",
    "TABLES",
    "TABLE_I",
    "TABLE_II",
    "TEST_EVENTS_UNIT1",
    "DetectionRow",
    "PaperFigure",
    "PaperTable",
    "SampleRow",
    "table",
]

TOOLS_TRAIN_KG = (0.0, 2.0, 5.0)
TOOLS_TEST_KG = (0.0, 2.0, 3.3, 5.0)

#: Table I: training data, minutes per tool, per unit and scenario (unit 3 has no collisions).
TABLE_I: dict[str, dict[str, dict[float, float]]] = {
    "unit 1": {"free_motion": dict.fromkeys(TOOLS_TRAIN_KG, 120.0),
               "collision": dict.fromkeys(TOOLS_TRAIN_KG, 70.0)},
    "unit 2": {"free_motion": dict.fromkeys(TOOLS_TRAIN_KG, 120.0),
               "collision": dict.fromkeys(TOOLS_TRAIN_KG, 70.0)},
    "unit 3": {"free_motion": dict.fromkeys(TOOLS_TRAIN_KG, 25.0), "collision": {}},
}
#: Table II: test data, minutes per tool, the same for units 1, 2 and 3.
TABLE_II: dict[str, dict[float, float]] = {
    "free_motion": dict.fromkeys(TOOLS_TEST_KG, 15.0),
    "collision": dict.fromkeys(TOOLS_TEST_KG, 5.0),
}
#: Collisions in unit 1's test set per tool (Tables III–V, X; 245 in all, §III).
TEST_EVENTS_UNIT1: dict[float, int] = {0.0: 62, 2.0: 62, 3.3: 60, 5.0: 61}


@dataclass(frozen=True)
class DetectionRow:
    """One line of a DD/DF/FPn table: a method (and setting) on one tool, or the total (tool None)."""

    method: str
    tool_kg: float | None
    missed: float | None
    events: int | None
    dd_ms: float | None
    fpn: float | None
    free_minutes: float | None
    setting: str = ""

    @property
    def fpn_per_hour(self) -> float | None:
        """Return the false-positive count per hour of free motion (count / free-motion hours)."""
        if self.fpn is None or not self.free_minutes:
            return None
        return self.fpn * 60.0 / self.free_minutes


@dataclass(frozen=True)
class SampleRow:
    """One line of Table IX: per-sample precision, recall and F1 of a method at one threshold."""

    method: str
    tool_kg: float
    threshold: float
    precision: float
    recall: float
    f1: float


@dataclass(frozen=True)
class PaperTable:
    """A table of the paper: key ('III'), title, what it compares, its rows and transcription notes."""

    key: str
    title: str
    condition: str
    rows: tuple[DetectionRow, ...] = ()
    sample_rows: tuple[SampleRow, ...] = ()
    notes: tuple[str, ...] = ()
    extra: dict[str, float] = field(default_factory=dict)

    def row(self, method: str, tool_kg: float | None, setting: str = "") -> DetectionRow | None:
        """Return the row of `method` (and `setting`) for a tool mass (None = total), or None."""
        for r in self.rows:
            if r.method == method and r.tool_kg == tool_kg and r.setting == setting:
                return r
        return None

    def sample_row(self, method: str, tool_kg: float, threshold: float) -> SampleRow | None:
        """Return the Table IX row of `method` at `tool_kg` and `threshold`, or None."""
        for r in self.sample_rows:
            if r.method == method and r.tool_kg == tool_kg and r.threshold == threshold:
                return r
        return None

    def methods(self) -> list[str]:
        """Return the method labels in the paper's order."""
        names = [r.method for r in self.rows] + [r.method for r in self.sample_rows]
        return list(dict.fromkeys(names))


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the paper: its settings and findings as the text states them (no plotted values)."""

    key: str
    title: str
    settings: dict[str, float | tuple[float, ...] | str]
    findings: tuple[str, ...]
    values: dict[str, float] | None = None


def _tool(text: str) -> float | None:
    return None if text.strip().lower() == "total" else float(text)


def _df(text: str) -> tuple[float | None, int | None]:
    text = text.strip()
    if "/" in text:
        missed, events = text.split("/")
        return float(missed), int(events)
    return float(text), None


def _free_minutes(tool_kg: float | None, per_tool: float, total: float) -> float:
    return total if tool_kg is None else per_tool


def _detection_rows(block: str, per_tool_min: float = 15.0, total_min: float = 60.0,
                    settings: tuple[str, ...] = ("",)) -> tuple[DetectionRow, ...]:
    """Parse 'tool | method | DF DD FPn [| DF DD FPn …]' lines, one DF/DD/FPn group per setting."""
    rows = []
    for line in block.strip().splitlines():
        tool_text, method, *groups = (part.strip() for part in line.split("|"))
        tool = _tool(tool_text)
        if len(groups) != len(settings):
            raise ValueError(f"paper row {line!r}: expected {len(settings)} DF/DD/FPn groups")
        for setting, group in zip(settings, groups, strict=True):
            df_text, dd_text, fpn_text = group.split()
            missed, events = _df(df_text)
            rows.append(DetectionRow(method, tool, missed, events, float(dd_text), float(fpn_text),
                                     _free_minutes(tool, per_tool_min, total_min), setting))
    return tuple(rows)


def _sample_rows(block: str, threshold: float) -> tuple[SampleRow, ...]:
    rows = []
    for line in block.strip().splitlines():
        tool_text, method, values = (part.strip() for part in line.split("|"))
        precision, recall, f1 = (float(v) for v in values.split())
        rows.append(SampleRow(method, float(tool_text), threshold, precision, recall, f1))
    return tuple(rows)


_TABLE_III = """
0.0 | FC | 8/62 40.5 80
0.0 | 1D CNN | 0/62 15.4 26
0.0 | MNN | 0/62 15.75 13
2.0 | FC | 8/62 34.3 61
2.0 | 1D CNN | 1/62 15.4 14
2.0 | MNN | 0/62 12.88 8
3.3 | FC | 11/60 38.5 64
3.3 | 1D CNN | 0/60 14.3 27
3.3 | MNN | 0/60 12.39 9
5.0 | FC | 20/61 38.4 89
5.0 | 1D CNN | 2/61 17.7 60
5.0 | MNN | 1/61 16.57 25
Total | FC | 46/245 37.9 293
Total | 1D CNN | 2/245 15.7 126
Total | MNN | 1/245 14.4 54
"""

_TABLE_IV = """
0.0 | Ver 1 | 0/62 15.75 13
0.0 | Ver 2 | 1/62 13.64 10
0.0 | Ver 3 | 0/62 13.96 0
0.0 | Ver 4 | 0/62 13.55 0
2.0 | Ver 1 | 0/62 12.88 8
2.0 | Ver 2 | 1/62 12.43 3
2.0 | Ver 3 | 0/62 12.14 0
2.0 | Ver 4 | 0/62 12.08 0
3.3 | Ver 1 | 0/60 12.39 9
3.3 | Ver 2 | 0/60 12.58 19
3.3 | Ver 3 | 0/60 11.98 13
3.3 | Ver 4 | 0/60 11.48 5
5.0 | Ver 1 | 1/61 16.57 25
5.0 | Ver 2 | 1/61 15.63 59
5.0 | Ver 3 | 1/61 14.59 42
5.0 | Ver 4 | 0/61 13.67 26
Total | Ver 1 | 1/245 14.40 54
Total | Ver 2 | 3/245 13.57 89
Total | Ver 3 | 1/245 13.17 55
Total | Ver 4 | 0/245 12.70 31
"""

_TABLE_V = """
0.0 | MNN | 0/62 13.6 0
0.0 | MNN w/ CF | 0/62 18.1 0
0.0 | 1D CNN | 0/62 18.2 30
0.0 | 1D CNN w/ CF | 0/62 28.7 3
0.0 | MOB | 3/62 27.3 5
0.0 | MOB w/ CF | 3/62 33.0 0
2.0 | MNN | 0/62 12.1 0
2.0 | MNN w/ CF | 0/62 14.0 0
2.0 | 1D CNN | 0/62 12.6 35
2.0 | 1D CNN w/ CF | 0/62 18.0 0
2.0 | MOB | 2/62 24.5 2
2.0 | MOB w/ CF | 2/62 27.42 0
3.3 | MNN | 0/60 11.5 5
3.3 | MNN w/ CF | 0/60 13.7 0
3.3 | 1D CNN | 1/60 11.8 69
3.3 | 1D CNN w/ CF | 2/60 16.9 5
3.3 | MOB | 3/60 23.5 33
3.3 | MOB w/ CF | 4/60 25.9 17
5.0 | MNN | 0/61 13.7 26
5.0 | MNN w/ CF | 0/61 15.3 4
5.0 | 1D CNN | 1/61 14.8 142
5.0 | 1D CNN w/ CF | 1/61 21.8 24
5.0 | MOB | 3/61 21.8 48
5.0 | MOB w/ CF | 11/61 33.2 29
Total | MNN | 0/245 12.7 31
Total | MNN w/ CF | 0/245 15.3 4
Total | 1D CNN | 2/245 14.4 276
Total | 1D CNN w/ CF | 3/245 21.3 32
Total | MOB | 11/245 26.4 88
Total | MOB w/ CF | 20/245 29.9 46
"""

_TABLE_VI = """
Total | Unit 1 | 0/259 11.4 508 | 0/259 13.0 542 | 0/259 11.3 617 | 0 11.9 555.67
Total | Unit 1, 2 | 0/259 11.4 322 | 0/259 11.2 287 | 1/259 11.8 394 | 0.33 11.5 334.33
"""

_TABLE_VII = """
0.0 | MNN w/o CF | 0/66 11.2 2
0.0 | MNN w/ CF | 0/66 13.6 1
2.0 | MNN w/o CF | 1/62 14.1 3
2.0 | MNN w/ CF | 1/62 16.5 1
3.3 | MNN w/o CF | 0/64 11.2 6
3.3 | MNN w/ CF | 0/64 13.4 2
5.0 | MNN w/o CF | 0/67 14.4 21
5.0 | MNN w/ CF | 0/67 17.1 2
Total | MNN w/o CF | 1/259 12.7 32
Total | MNN w/ CF | 1/259 15.1 6
"""

_TABLE_VIII = """
0.0 | w/o FP handling | 0 13.6 0
0.0 | CF | 0 18.1 0
0.0 | Ensemble | 0 14.6 0
0.0 | CF w/ Ensemble | 0 20.5 0
2.0 | w/o FP handling | 0 12.1 0
2.0 | CF | 0 14.0 0
2.0 | Ensemble | 0 13.5 0
2.0 | CF w/ Ensemble | 0 15.8 0
3.3 | w/o FP handling | 0 11.5 5
3.3 | CF | 0 13.7 0
3.3 | Ensemble | 0 13.0 0
3.3 | CF w/ Ensemble | 0 15.4 0
5.0 | w/o FP handling | 0 13.7 26
5.0 | CF | 0 15.3 4
5.0 | Ensemble | 1 15.5 6
5.0 | CF w/ Ensemble | 1 18.4 2
Total | w/o FP handling | 0 12.7 31
Total | CF | 0 15.3 4
Total | Ensemble | 1 14.1 6
Total | CF w/ Ensemble | 1 17.5 2
"""

_TABLE_IX_05 = """
0.0 | MNN | 0.9995 0.9507 0.9745
0.0 | 1D CNN | 0.9986 0.9262 0.9610
0.0 | MOB | 0.9992 0.6625 0.7968
2.0 | MNN | 0.9990 0.9574 0.9778
2.0 | 1D CNN | 0.9971 0.9352 0.9651
2.0 | MOB | 0.9984 0.7088 0.8290
3.3 | MNN | 0.9913 0.9425 0.9663
3.3 | 1D CNN | 0.9832 0.9061 0.9431
3.3 | MOB | 0.9852 0.5881 0.7365
5.0 | MNN | 0.8845 0.9031 0.8937
5.0 | 1D CNN | 0.8383 0.8603 0.8491
5.0 | MOB | 0.9702 0.4441 0.6093
"""

_TABLE_IX_099 = """
0.0 | MNN | 1.0 0.9282 0.9628
0.0 | 1D CNN | 0.9993 0.9201 0.9581
0.0 | MOB | 0.9992 0.6625 0.7968
2.0 | MNN | 1.0 0.9389 0.9685
2.0 | 1D CNN | 0.9992 0.9300 0.9634
2.0 | MOB | 0.9984 0.7088 0.8290
3.3 | MNN | 0.9993 0.9131 0.9543
3.3 | 1D CNN | 0.9909 0.9008 0.9437
3.3 | MOB | 0.9852 0.5881 0.7365
5.0 | MNN | 0.9743 0.8565 0.9116
5.0 | 1D CNN | 0.8868 0.8477 0.8668
5.0 | MOB | 0.9702 0.4441 0.6093
"""

_TABLE_X = """
0.0 | FC | 0/62 17.9 60 | 0/62 20.0 45 | 0/62 19.5 39 | 0/62 17.9 41
0.0 | MNN | 0/62 15.0 1 | 0/62 15.5 0 | 0/62 14.8 1 | 0/62 13.6 0
0.0 | 1D CNN | 0/62 18.2 8 | 0/62 14.9 6 | 0/62 15.8 4 | 0/62 16.5 5
2.0 | FC | 1/62 15.3 66 | 0/62 14.8 53 | 0/62 13.2 48 | 0/62 13 34
2.0 | MNN | 0/62 12.9 1 | 0/62 12.9 1 | 0/62 12.1 0 | 0/62 12.1 0
2.0 | 1D CNN | 0/62 13.5 10 | 0/62 13.4 10 | 0/62 12.7 11 | 0/62 12.7 7
3.3 | FC | 1/60 18.3 106 | 0/60 12.5 86 | 0/60 11.9 82 | 0/60 11.8 78
3.3 | MNN | 1/60 15.7 8 | 0/60 12.8 7 | 0/60 12.2 8 | 0/60 11.5 5
3.3 | 1D CNN | 0/60 14.0 28 | 0/60 13.1 20 | 0/60 12.8 22 | 0/60 12.6 21
5.0 | FC | 2/61 17.9 136 | 2/61 15.0 130 | 1/61 15.2 115 | 1/61 12.7 111
5.0 | MNN | 1/61 14.7 35 | 1/61 14.7 30 | 0/61 14.0 25 | 0/61 13.7 26
5.0 | 1D CNN | 1/61 16.5 52 | 1/61 15.4 51 | 1/61 14.7 53 | 1/61 14.0 53
Total | FC | 2/245 17.4 367 | 2/245 15.6 313 | 1/245 15.0 283 | 1/245 13.8 262
Total | MNN | 1/245 14.6 44 | 1/245 14.0 37 | 0/245 13.3 33 | 0/245 12.7 31
Total | 1D CNN | 1/245 15.6 97 | 1/245 14.2 86 | 1/245 14.0 89 | 1/245 13.9 85
"""

DATA_AMOUNTS = ("25%", "50%", "75%", "100%")
NETWORKS = ("1", "2", "3", "avg")

TABLES: dict[str, PaperTable] = {t.key: t for t in (
    PaperTable("III", "Performance according to the network structure",
               "input Ver 1, threshold 0.99, unit 1 test set (Table II); average of 3 models",
               _detection_rows(_TABLE_III)),
    PaperTable("IV", "Performance according to the input variable",
               "MNN, threshold 0.99, unit 1 test set (Table II); average of 3 models",
               _detection_rows(_TABLE_IV),
               notes=("Ver 1 repeats Table III's MNN row (the same experiment).",)),
    PaperTable("V", "Performance of existing methods and MNN",
               "MNN with Ver 4, 1-D CNN with Ver 2 (Park et al.), MOB + friction model (Lee et al.); "
               "threshold 0.99; CF t_c = 3 ms where marked",
               _detection_rows(_TABLE_V),
               notes=("The text of §III-D says MOB misses 10 of 245 with 26.5 ms DD; the table says "
                      "11/245 and 26.4 ms. The table's values are kept.",)),
    PaperTable("VI", "Direct transfer of the baseline network according to the number of source robots",
               "MNN Ver 4 baselines trained on unit 1 or units 1, 2 (equal data), tested on unit 3 "
               "(20 min collisions, 259 events; 60 min free motion)",
               _detection_rows(_TABLE_VI, total_min=60.0, settings=NETWORKS),
               notes=("The 'avg' DF is the mean count over the three networks (0 and 0.33).",)),
    PaperTable("VII", "Test result of the transferred network on the target robot",
               "MNN Ver 4 fine-tuned on unit 3 (r_col = 2.5 %, 50 epochs, lr 2e-6), threshold 0.99",
               _detection_rows(_TABLE_VII),
               notes=("The text quotes the CF total as 'DD: 15.1 mm'; it means ms.",)),
    PaperTable("VIII", "Performance according to FP handling methods",
               "MNN Ver 4, threshold 0.99; CF t_c = 3 ms; ensemble = AND of 2 networks",
               _detection_rows(_TABLE_VIII),
               notes=("DF is printed as a bare count without the number of events; events stay None.",
                      "'w/o FP handling' and 'CF' repeat Table V's MNN and MNN w/ CF rows.")),
    PaperTable("IX", "F1 score of MNN, 1-D CNN and MOB",
               "per-sample precision / recall / F1 at thresholds 0.5 and 0.99, per tool (no total row)",
               sample_rows=_sample_rows(_TABLE_IX_05, 0.5) + _sample_rows(_TABLE_IX_099, 0.99),
               notes=("MOB's rows are identical at both thresholds (its output is an alarm, not a score).",
                      "ROC-AUC of the MNN per tool is from the text of Appendix B."),
               extra={"roc_auc_mnn_0": 0.9641, "roc_auc_mnn_2": 0.9694,
                      "roc_auc_mnn_3.3": 0.9566, "roc_auc_mnn_5": 0.9281}),
    PaperTable("X", "Performance according to the amount of data on FC, MNN and 1-D CNN with input Ver 4",
               "threshold 0.99; trained on 25/50/75/100 % of Table I",
               _detection_rows(_TABLE_X, settings=DATA_AMOUNTS),
               notes=("25 % is stated in §III-C as 90 min of free motion and 50 min of collisions.",)),
)}

FIGURES: dict[str, PaperFigure] = {
    "9": PaperFigure(
        "Fig. 9", "Transfer learning performance according to fine-tuning epochs",
        {"collision_ratio": 0.05, "learning_rate": 2e-6, "threshold": 0.99},
        ("Free-motion-only fine-tuning: DF and DD diverge within a few epochs while FPn drops to zero.",
         "Data mixture: DD and DF converge to a value without divergence; FPn decreases and converges.")),
    "10": PaperFigure(
        "Fig. 10", "Transfer learning performance with various ratios of collision labels",
        {"collision_ratios": (0.10, 0.05, 0.025, 0.0125, 0.00625, 0.003125),
         "baseline": "direct transfer of the units 1, 2 baseline "
                     "(Table VI avg: 0.33/259, 11.5 ms, 334.33 FPn)"},
        ("DF and DD converge in all cases; the higher the collision ratio the more sensitive the network.",
         "A higher collision ratio gives more FPn.",
         "The chosen ratio for the final model (Table VII) is 2.5 % at 50 fine-tuning epochs.")),
}


def table(key: str) -> PaperTable:
    """Return the paper table with Roman numeral `key` ('III' … 'X'); KeyError names the known ones."""
    try:
        return TABLES[key]
    except KeyError:
        raise KeyError(f"no transcribed paper table {key!r}; known: {', '.join(TABLES)}") from None
