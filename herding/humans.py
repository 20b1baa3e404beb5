"""Reader for the lab's released human trials (FabLtt/ExplainedDecisions ``Data/`` layout).

One JSON object per trial, plain or gzip-compressed (recognised by content or a ``.gz`` suffix);
the layout is described in ``shared/human/README.md``. The reader returns the project's
``Trial`` (``herding.record``):

- Coordinates: Unity's ground plane is x–z (y is up); Unity (x, z) becomes our (x, y), in m,
  shifted so that the field centre (the mid-point of the fences) is the origin.
- Herders are ordered by the project's convention: herder 0 is the one that starts at the
  bottom (lower y), herder 1 the top one (in the released data that is lab herder 2, then 1);
  each driver dict keeps the lab's ``IDNumber`` as "lab_id".
- Times: META TimeStamps minus the first, s.
- The task config starts from the ``lab-2020`` preset and takes from the file: dt = 1 /
  FixedUpdate, the field from the fences' positions, the region from ContainmentAreas (centre,
  radius = Size.x / 2), the target and herder diameters, the repulsion distance and force cap,
  the number of targets, MaxTrialLength and the "<n> consecutive seconds" of SuccessCriteria.
  The layout is read from the first frame (it is static in the released data). Lengths are
  rounded to 1 µm, which removes the file's float32 noise (0.949999988 m → 0.95 m).
  Two values are set for human data rather than read: ``herder_max_speed`` = HUMAN_MAX_SPEED
  and the spawn area (see ``_config``). A layout that makes no valid TaskConfig gives
  ``config=None`` and the reason in meta["config_error"].
- Outcome: success from META TrialSuccess; the recording stops when the trial ends, so
  completion_time_s is the recording's duration for a success (None otherwise).
- meta: "source" ("lab"), "file", "reference_id", "pair_num", "trial_num", and
  "targeted_target": per herder (in our order) the lab's per-frame label of the target it
  pursues, 0 = none, v = the target with IDNumber v (index v − 1 of target_pos; the released
  files list the targets in IDNumber order).
- Velocities are not stored (None); positions are what the lab recorded.

For comparing herders with people (``policies.compare``): ``read_human_dir`` reads a folder
that mixes lab files and the project's own recordings (``herding.record``), ``human_group``
tells an expert pair from a novice pair by the drivers' "type" (the lab's Herders[].Type:
human_expert, human_novice; a recording of people carries the same key), and ``lab_labels``
gives the lab's per-frame target labels as target indices.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import os
import re
import zlib
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from herding.config import ConfigError, TaskConfig, preset
from herding.errors import InputError
from herding.record import Trial, read_trial

__all__ = [
    "HUMAN_GROUPS",
    "HUMAN_MAX_SPEED",
    "HumanDataError",
    "human_group",
    "lab_labels",
    "read_human_dir",
    "read_lab_dir",
    "read_lab_trial",
]

HUMAN_MAX_SPEED = 10.0
"""Herder speed limit per axis in configs built for human data, m/s. [inferred] The herders were
steered with a touch pen and exceed the paper's 1 m/s per axis (the released sample reaches
≈ 4.6 m/s); 10 m/s lets a replay of a human path follow every recorded move exactly."""

_LENGTH_DECIMALS = 6  # lengths rounded to 1 µm (the file stores float32 values)
_SPAWN_STEP = 1e-3  # a reduced spawn half-extent is rounded down to whole mm
_HOLD_RE = re.compile(r"(\d+(?:\.\d+)?)\s+consecutive\s+seconds", re.IGNORECASE)
_GZIP_MAGIC = b"\x1f\x8b"
_LAB_SUFFIXES = (".json", ".json.gz")
_RECORDING_SUFFIXES = (".jsonl", ".jsonl.gz")

HUMAN_GROUPS: dict[str, str] = {"human_expert": "expert", "human_novice": "novice"}
"""A driver "type" → the group of a pair of people whose drivers both have it."""


class HumanDataError(InputError):
    """A lab trial file is unreadable or invalid; the message names the file and the key."""


class _LabFile:
    """Checked access to one parsed lab file; every fault is a HumanDataError naming it."""

    def __init__(self, path: Path, data: Any) -> None:
        self.path = path
        if not isinstance(data, dict):
            self.fail(f"the top level is a {type(data).__name__}, not a JSON object")
        self.data: dict[str, Any] = data

    def fail(self, message: str) -> NoReturn:
        """Raise the HumanDataError for ``message``."""
        raise HumanDataError(f"{self.path}: {message}")

    def get(self, obj: Any, key: str, where: str) -> Any:
        """``obj[key]``, where ``obj`` is the object at ``where`` (for the message)."""
        if not isinstance(obj, dict):
            self.fail(f"{where} is not a JSON object")
        if key not in obj:
            self.fail(f"missing key {where}.{key}" if where else f"missing key {key}")
        return obj[key]

    def number(self, obj: Any, key: str, where: str) -> float:
        """``obj[key]`` as a finite number."""
        value = self.get(obj, key, where)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value
        ):
            self.fail(f"{where}.{key} must be a finite number, got {value!r}")
        return float(value)

    def items(self, obj: Any, key: str, where: str) -> list[Any]:
        """``obj[key]`` as a non-empty list."""
        value = self.get(obj, key, where)
        if not isinstance(value, list) or not value:
            self.fail(f"{where}.{key} must be a non-empty list")
        return value

    def frames(self, obj: Any, key: str, where: str, n_frames: int) -> list[Any]:
        """``obj[key]`` as a per-frame list of length ``n_frames``."""
        value = self.items(obj, key, where)
        if len(value) != n_frames:
            self.fail(f"{where}.{key} has {len(value)} frames, META.TimeStamps has {n_frames}")
        return value

    def xz(self, values: list[Any], where: str) -> np.ndarray:
        """(N, 2) Unity (x, z) of a list of {x, y, z} objects, m, all finite."""
        try:
            out = np.array([(v["x"], v["z"]) for v in values], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            self.fail(f"{where} must hold {{x, y, z}} objects with numeric x and z")
        if not np.all(np.isfinite(out)):
            self.fail(f"{where} holds NaN or infinite positions")
        return out

    def size(self, obj: Any, where: str) -> float:
        """Diameter (Size.x of the first frame) of an object, m."""
        return float(self.xz(self.items(obj, "Size", where)[:1], f"{where}.Size")[0, 0])


def _load(path: Path) -> Any:
    """The parsed JSON of a lab file, gunzipped when it is gzip data."""
    raw = path.read_bytes()
    is_gzip = raw[:2] == _GZIP_MAGIC
    if path.name.endswith(".gz") and not is_gzip:
        raise HumanDataError(f"{path}: not gzip data (the name ends in .gz)")
    if is_gzip:
        try:
            raw = gzip.decompress(raw)
        except EOFError as e:
            raise HumanDataError(f"{path}: truncated gzip data: {e}") from None
        except (OSError, zlib.error) as e:
            raise HumanDataError(f"{path}: corrupt gzip data: {e}") from None
    try:
        return json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise HumanDataError(f"{path}: invalid JSON: {e}") from None


def _round(length: float) -> float:
    """A length in m rounded to 1 µm, as a Python float."""
    return round(float(length), _LENGTH_DECIMALS)


def _config(
    lab: _LabFile,
    centre: np.ndarray,
    extent: np.ndarray,
    herders: list[Any],
    targets: list[Any],
) -> TaskConfig:
    """The task of one lab file, from the lab-2020 preset (raises ConfigError if invalid).

    The spawn area is not in the file (the targets' recorded first positions are): the
    preset's ±0.6 × ±0.3 m around the region centre is kept where it fits the field and
    otherwise reduced, rounded down to whole mm, until it does (TaskConfig requires it to
    fit; for the novice files' region at (−0.6, 0.3) that is ±0.337 × ±0.187 m).
    """
    meta = lab.get(lab.data, "META", "")
    area = lab.get(lab.data, "ContainmentAreas", "")
    region = lab.xz(lab.items(area, "Position", "ContainmentAreas")[:1],
                    "ContainmentAreas.Position")[0] - centre
    text = lab.get(meta, "SuccessCriteria", "META")
    match = _HOLD_RE.search(text) if isinstance(text, str) else None
    if match is None:
        lab.fail(f"META.SuccessCriteria gives no '<n> consecutive seconds': {text!r}")
    rate = lab.number(meta, "FixedUpdate", "META")
    if rate <= 0:
        lab.fail(f"META.FixedUpdate must be > 0 Hz, got {rate!r}")
    first = targets[0]
    base = preset("lab-2020")
    target_diameter = _round(lab.size(first, "Targets[0]"))
    free = extent / 2.0 - target_diameter / 2.0 - np.abs(region)
    spawn = [min(keep, math.floor(room / _SPAWN_STEP) * _SPAWN_STEP) for keep, room in
             zip((base.spawn_half_x, base.spawn_half_y), free, strict=True)]
    return base.replace(
        dt=1.0 / rate,
        field_width=_round(extent[0]),
        field_height=_round(extent[1]),
        region_x=_round(region[0]),
        region_y=_round(region[1]),
        region_radius=_round(lab.size(area, "ContainmentAreas") / 2.0),
        n_targets=len(targets),
        target_diameter=target_diameter,
        herder_diameter=_round(lab.size(herders[0], "Herders[0]")),
        herder_max_speed=HUMAN_MAX_SPEED,
        repulsion_distance=_round(lab.number(first, "RepulsionDistanceThreshold", "Targets[0]")),
        repulsion_force_max=lab.number(first, "RepulsionForceMax", "Targets[0]"),
        success_hold_s=float(match.group(1)),
        trial_length_s=lab.number(meta, "MaxTrialLength", "META"),
        spawn_half_x=max(spawn[0], 0.0),
        spawn_half_y=max(spawn[1], 0.0),
    )


def read_lab_trial(path: str | os.PathLike[str]) -> Trial:
    """One lab trial file as a Trial (see the module docstring for the mapping).

    Raises HumanDataError naming the file and the missing or invalid key: unreadable gzip or
    JSON, a missing key, per-frame lists of different lengths, non-finite positions.
    """
    path = Path(path)
    lab = _LabFile(path, _load(path))
    meta = lab.get(lab.data, "META", "")
    stamps = lab.items(meta, "TimeStamps", "META")
    n = len(stamps)
    if not all(isinstance(s, (int, float)) and not isinstance(s, bool) for s in stamps):
        lab.fail("META.TimeStamps must hold numbers")
    time_s = np.array(stamps, dtype=np.float64)
    if not np.all(np.isfinite(time_s)):
        lab.fail("META.TimeStamps holds NaN or infinite values")
    time_s = time_s - time_s[0]
    if "FileLength" in meta and meta["FileLength"] != n:
        lab.fail(f"META.FileLength is {meta['FileLength']!r}, META.TimeStamps has {n} frames")
    success = lab.get(meta, "TrialSuccess", "META")
    if success not in (0, 1):
        lab.fail(f"META.TrialSuccess must be 0 or 1, got {success!r}")

    fences = lab.items(lab.data, "Fences", "")
    posts = np.concatenate([
        lab.xz(lab.items(f, "Position", f"Fences[{i}]")[:1], f"Fences[{i}].Position")
        for i, f in enumerate(fences)
    ])
    lo, hi = posts.min(0), posts.max(0)
    centre = np.round((lo + hi) / 2.0, _LENGTH_DECIMALS)

    herders = lab.items(lab.data, "Herders", "")
    if len(herders) != 2:
        lab.fail(f"Herders has {len(herders)} entries, the task has 2")
    targets = lab.items(lab.data, "Targets", "")
    paths = [lab.xz(lab.frames(h, "Position", f"Herders[{i}]", n), f"Herders[{i}].Position")
             for i, h in enumerate(herders)]
    target_pos = np.stack(
        [lab.xz(lab.frames(t, "Position", f"Targets[{i}]", n), f"Targets[{i}].Position")
         for i, t in enumerate(targets)], 1) - centre
    order = sorted(range(2), key=lambda i: paths[i][0, 1])  # herder 0 starts at the bottom
    drivers, targeted = [], []
    for i in order:
        where = f"Herders[{i}]"
        labels = lab.frames(herders[i], "TargetedTarget", where, n)
        if not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= len(targets)
                   for v in labels):
            lab.fail(f"{where}.TargetedTarget must hold target numbers 0..{len(targets)}")
        targeted.append(labels)
        drivers.append({
            "name": "human",
            "type": lab.get(herders[i], "Type", where),
            "controller": lab.get(herders[i], "Controller", where),
            "lab_id": herders[i].get("IDNumber"),
        })

    info: dict[str, Any] = {
        "source": "lab",
        "file": path.name,
        "reference_id": meta.get("ReferenceID"),
        "pair_num": meta.get("PairNum"),
        "trial_num": meta.get("TrialNum"),
        "targeted_target": targeted,
    }
    try:
        config: TaskConfig | None = _config(lab, centre, hi - lo, herders, targets)
    except ConfigError as e:
        config = None
        info["config_error"] = str(e)
    try:
        return Trial(
            config=config,
            seed=None,
            drivers=drivers,
            time_s=time_s,
            herder_pos=np.stack([paths[i] for i in order], 1) - centre,
            target_pos=target_pos,
            outcome={
                "success": success == 1,
                "completion_time_s": float(time_s[-1]) if success == 1 else None,
                "frames": n,
            },
            meta=info,
        )
    except ValueError as e:
        raise HumanDataError(f"{path}: {e}") from None


def read_lab_dir(path: str | os.PathLike[str]) -> list[Trial]:
    """Every ``*.json`` and ``*.json.gz`` lab trial in a folder, sorted by file name."""
    folder = Path(path)
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder} is not a folder")
    names = sorted(p.name for p in folder.iterdir()
                   if p.is_file() and p.name.endswith(_LAB_SUFFIXES))
    return [read_lab_trial(folder / name) for name in names]


def read_human_dir(path: str | os.PathLike[str]) -> list[Trial]:
    """Every trial in a folder, sorted by file name: lab files (``*.json``, ``*.json.gz``) and
    the project's recordings (``*.jsonl``, ``*.jsonl.gz``); other files are ignored.

    A recording's meta gains "file" (its name) where it has none, as a lab trial's has. A
    faulty file raises HumanDataError or RecordingError naming the file and the fault (target
    labels included, see ``lab_labels``).
    """
    folder = Path(path)
    if not folder.is_dir():
        raise NotADirectoryError(f"{folder} is not a folder")
    names = sorted(p.name for p in folder.iterdir()
                   if p.is_file() and p.name.endswith(_LAB_SUFFIXES + _RECORDING_SUFFIXES))
    trials = []
    for name in names:
        if name.endswith(_RECORDING_SUFFIXES):
            trial = read_trial(folder / name)
            if "file" not in trial.meta:
                trial = dataclasses.replace(trial, meta={**trial.meta, "file": name})
        else:
            trial = read_lab_trial(folder / name)
        lab_labels(trial, folder / name)
        trials.append(trial)
    return trials


def human_group(trial: Trial) -> str | None:
    """'expert' or 'novice' when both drivers are people of that group (``HUMAN_GROUPS``, by
    the drivers' "type"), None for any other pair (agents, mixed pairs, no type)."""
    groups = {HUMAN_GROUPS.get(d.get("type", "")) for d in trial.drivers}
    return groups.pop() if len(groups) == 1 else None


def lab_labels(trial: Trial, source: str | os.PathLike[str] | None = None) -> np.ndarray | None:
    """(F, 2) the target each herder pursues by the lab's label (meta "targeted_target", in
    herder order), as an index into target_pos, −1 for none; None when there are no labels.

    Raises HumanDataError naming ``source`` (default: meta "file") when the labels are not 2
    lists of F target numbers 0..T.
    """
    labels = trial.meta.get("targeted_target")
    if labels is None:
        return None
    where = f"{source or trial.meta.get('file', 'trial')}: meta.targeted_target"
    try:
        raw = np.asarray(labels)
    except ValueError:
        raise HumanDataError(f"{where} must be 2 lists of {trial.frames} labels") from None
    if raw.shape != (2, trial.frames):
        raise HumanDataError(f"{where} must be 2 lists of {trial.frames} labels, got shape "
                             f"{raw.shape}")
    if raw.dtype.kind not in "iu" or np.any(raw < 0) or np.any(raw > trial.n_targets):
        raise HumanDataError(f"{where} must hold target numbers 0..{trial.n_targets}")
    return raw.T.astype(np.int64) - 1
