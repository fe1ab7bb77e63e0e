"""A campaign's folder: which config it holds, which runs are complete, files written atomically.

Layout::

    OUT/campaign.yaml        the resolved config without seed and bounds, and its SHA-256 (written first)
    OUT/campaign.lock        held (flock) while a campaign works in the folder
    OUT/campaign.log         appended: runs started, skipped, done, failed with their tracebacks
    OUT/runs/s0001/ ...      one results folder per seed, each written by run() and renamed when complete
    OUT/campaign.csv, campaign.json, report.html

A run is complete when its folder exists (run() renames it into place only once everything is
written), its ``summary.json`` reads with its seed, and its ``config.yaml`` hashes to the config this
campaign would fly for that seed (or differs only by settings it predates, at their defaults here). The
bounds judge a run after the flight and are left out of the hash (changing them re-judges the runs
without flying them again), as is the scenario's description.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
import time
from contextlib import contextmanager
from pathlib import Path

import yaml

from evnav.config import ConfigError, ScenarioConfig

MANIFEST = "campaign.yaml"
_NOT_FLOWN = ("bounds", "description")


def flight_config(cfg: ScenarioConfig | dict, *, seed: bool = True) -> dict:
    """The resolved config as plain data without what does not change the flight (bounds, description), and
    without the seed when ``seed`` is False (a campaign's config, common to its runs)."""
    d = cfg.model_dump(mode="json") if isinstance(cfg, ScenarioConfig) else dict(cfg)
    drop = _NOT_FLOWN + (() if seed else ("seed",))
    return {k: v for k, v in d.items() if k not in drop}


def config_hash(data: dict) -> str:
    """SHA-256 of the config's canonical JSON."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def flatten(d: dict, prefix: str = "") -> dict:
    """``{"nav": {"b": [1, 2]}}`` -> ``{"nav.b.0": 1, "nav.b.1": 2}``: every scalar by its dotted path."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            out.update(flatten({str(i): x for i, x in enumerate(v)}, key + "."))
        else:
            out[key] = v
    return out


def _defaults() -> dict:
    """Every setting's default, flattened (the default mission's config)."""
    return flatten(flight_config(ScenarioConfig()))


def first_difference(there: dict, here: dict) -> str | None:
    """The first setting that differs, as ``"nav.verify_sigma_mm is 3.0 there, 0.0 here"``. A setting
    missing there that is at its default here is the same: a folder written before the setting existed
    was flown as its default flies (a new setting's default keeps the old behaviour)."""
    a, b = flatten(there), flatten(here)
    defaults = None
    for key in list(b) + [k for k in a if k not in b]:
        if a.get(key, "(unset)") != b.get(key, "(unset)"):
            if key not in a:
                defaults = _defaults() if defaults is None else defaults
                if key in defaults and defaults[key] == b[key]:
                    continue
            return f"{key} is {a.get(key, '(unset)')!r} there, {b.get(key, '(unset)')!r} here"
    return None


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path`` and rename it over ``path``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class CampaignFolder:
    """The folder ``out`` of one campaign config (see the module docstring); its runs are named
    ``<prefix><key>``: ``s0001`` by seed, or ``k0001`` by sortie (:mod:`evnav.sim.sorties`)."""

    def __init__(self, out: Path, prefix: str = "s"):
        self.out = Path(out).absolute()
        self.runs = self.out / "runs"
        self.prefix = prefix

    def run_dir(self, key: int) -> Path:
        return self.runs / f"{self.prefix}{key:04d}"

    @contextmanager
    def locked(self):
        """Hold ``campaign.lock`` (refused in one line while another campaign works here)."""
        try:
            self.runs.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"--out {str(self.out)!r}: cannot create the campaign folder ({e.strerror})") from None
        with open(self.out / "campaign.lock", "w") as fh:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise ConfigError(f"--out {str(self.out)!r}: another campaign is running in this folder") from None
            yield self

    def claim(self, base: ScenarioConfig) -> None:
        """Write the manifest of ``base`` into a new folder, or check that the folder holds the same
        config; anything else in the folder is refused in one line naming the difference."""
        mine = flight_config(base, seed=False)
        path = self.out / MANIFEST
        if not path.exists():
            others = [p.name for p in self.out.iterdir() if p.name not in ("runs", "campaign.lock")]
            if others or any(self.runs.iterdir()):
                raise ConfigError(f"--out {str(self.out)!r} holds {sorted(others)[:3] or ['runs/']} but no {MANIFEST}: "
                                  "not a campaign folder; choose a new one")
            write_atomic(path, yaml.safe_dump({"config_sha256": config_hash(mine), "config": mine}, sort_keys=False))
            return
        try:
            there = yaml.safe_load(path.read_text())["config"]
        except (OSError, yaml.YAMLError, TypeError, KeyError):
            raise ConfigError(f"{path}: unreadable campaign manifest; choose a new --out") from None
        diff = first_difference(there, mine)
        if diff:
            raise ConfigError(f"--out {str(self.out)!r} holds another campaign: {diff}")

    def clean_stale(self) -> list[str]:
        """Remove the temporary folders of runs that were killed before their rename (run() names them
        ``.s0001.<random>``); the lock guarantees no live campaign is writing them."""
        stale = [p for p in self.runs.iterdir()
                 if p.is_dir() and re.fullmatch(rf"\.{re.escape(self.prefix)}\d{{4,}}\..+", p.name)]
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)
        return [p.name for p in stale]

    def completed(self, cfg: ScenarioConfig, key: int | None = None) -> dict | None:
        """The summary of the run ``key`` (default: seed ``cfg.seed``) if it is complete and was flown with
        ``cfg``; None if it has not run; a run folder flown with another config is refused in one line."""
        d = self.run_dir(cfg.seed if key is None else key)
        if not d.exists():
            return None
        try:
            summary = json.loads((d / "summary.json").read_text())
            flown = yaml.safe_load((d / "config.yaml").read_text())
        except (OSError, ValueError, yaml.YAMLError):
            raise ConfigError(f"{d}: incomplete run folder (no readable summary.json and config.yaml); "
                              "remove it to fly it again") from None
        want = flight_config(cfg)
        if summary.get("seed") != cfg.seed:
            raise ConfigError(f"{d} was flown with another config: seed {summary.get('seed')!r} in its summary")
        if config_hash(flight_config(flown)) != config_hash(want):
            diff = first_difference(flight_config(flown), want)
            if diff:
                raise ConfigError(f"{d} was flown with another config: {diff}")
        return summary

    def log(self, text: str) -> None:
        """Append a time-stamped entry to ``campaign.log``."""
        with open(self.out / "campaign.log", "a") as fh:
            fh.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {text.rstrip()}\n")
