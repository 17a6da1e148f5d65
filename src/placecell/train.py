"""Train the place model: scans → class ids of their cells → masked cross-entropy (the paper, §3.5.1).

:func:`train` opens the dataset, makes the protocol's split, labels the training scans with the
class space φ built from them, and runs epochs of augmented batches through the model and the
run's objective (:mod:`placecell.training.objectives`: the paper's masked cross-entropy, or a
triplet loss on the same encoder — the objective picks the batches and computes the loss; the
loop is the same). ``train.precision=bf16`` runs the forward pass under bfloat16 autocast (the
loss in float32). Every epoch it writes ``last.pt``; every
``val_every`` epochs it measures validation Recall@1 (18 m, mean over maps) through
:func:`placecell.evaluate.quick_recall` and keeps the best as ``best.pt``. A run resumes from
any of its checkpoints to the same weights an uninterrupted run reaches (CPU, same config).

Under ``torchrun`` each process trains on its share of every epoch (DDP); only rank 0 writes.

Example::

    from placecell.config import load_config
    run_dir = train(load_config("configs/lite.yaml", ["train.epochs=2"]))
    run_dir = train(load_config(run_dir / "config.yaml", ["train.epochs=4"]), resume=run_dir)
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from placecell.config import Config, ConfigError, TrainConfig, dump
from placecell.data import open_dataset
from placecell.data.record import DataError, ProblemLog
from placecell.evaluate import problem_summary
from placecell.models import build_model, count_parameters
from placecell.protocols import make_split
from placecell.report import make_progress
from placecell.runs import RunDir, atomic_write_bytes, atomic_write_text, create_run, find_run
from placecell.training import checkpoint as ck
from placecell.training import distributed
from placecell.training.data import TrainScans, make_loader, start_epoch
from placecell.training.logbook import Logbook, epoch_line
from placecell.training.objectives import build_objective
from placecell.training.optim import build_optimizer, build_scheduler
from placecell.training.views import make_view

VAL_METRIC = "recall@1/18m"  # the paper's headline number, mean over maps


@dataclass
class Progress:
    """Where the run is; what a checkpoint needs besides the module states."""

    epoch: int = 0  # completed epochs
    epoch_step: int = 0  # steps done in the epoch in progress
    step: int = 0  # global optimiser steps
    running: dict[str, float] = field(default_factory=lambda: {"loss": 0.0, "correct": 0.0, "count": 0.0})
    best: dict[str, Any] = field(default_factory=dict)


def train(cfg: Config, resume: Path | str | None = None) -> Path:
    """Train (or continue training) per ``cfg``; returns the run folder. Under torchrun, every rank calls it."""
    dist, device = distributed.setup(cfg.train.device)
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    try:
        return Trainer(cfg, resume, dist, device).run()
    finally:  # leave the caller's process as it was
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)
        distributed.teardown(dist)


def seed_everything(cfg: TrainConfig) -> None:
    """Fixed seeds, thread count and (where torch can) deterministic kernels: same seed, same run."""
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if cfg.deterministic:
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False
    random.seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)
    torch.manual_seed(cfg.seed)


def validate(model: torch.nn.Module, dataset: Any, split: Any, cfg: Config, device: torch.device) -> dict[str, Any]:
    """Validation Recall@1 through the evaluate helper, with the training run's eval decimation.

    Runs in a forked torch RNG, so validating (or not) never changes the training that follows.
    """
    from placecell.evaluate import EmbedSettings, quick_recall

    embed = EmbedSettings.from_config(cfg, workers=cfg.train.workers, device=str(device))
    devices = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        return quick_recall(model, dataset, split, cfg.eval, embed=embed)


class Trainer:
    """One run: data, model, loss, optimiser and schedule set up once; :meth:`run` does the epochs."""

    def __init__(self, cfg: Config, resume: Path | str | None, dist: distributed.Dist, device: torch.device) -> None:
        self.cfg, self.dist, self.device = cfg, dist, device
        seed_everything(cfg.train)
        self.dataset, self.split, records, labels, listing = _prepare_data(cfg)
        classes = self.classes = self.split.classes
        ckpt_path, ckpt = ck.load_checkpoint(resume) if resume is not None else (None, None)
        if ckpt is not None:
            ck.check_compatible(ckpt_path, ckpt, cfg, classes)

        self.objective = build_objective(cfg, classes).to(device)
        scans = TrainScans(self.dataset, records, labels, make_view(cfg.model.resolved(), cfg.augment), cfg.train.seed)
        batches = _make_batches(self.objective, scans, cfg, dist)
        self.steps = batches.steps
        self.loader = make_loader(scans, batches, cfg.train.workers, device.type == "cuda")
        heads = classes.num_classes if self.objective.has_head else None
        self.model = build_model(cfg.model, heads, seed=cfg.train.seed).to(device)
        self.optimizer = build_optimizer(self.model.parameters(), cfg.train)
        self.scheduler = build_scheduler(self.optimizer, cfg.train, self.steps)
        self.prog = Progress()
        if ckpt is not None:
            self._restore(ckpt_path, ckpt)
        self.net = self.model
        if dist.enabled:
            ids = [device.index] if device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.run_dir = _open_run(cfg, ckpt_path, dist)
        self.book = Logbook(self.run_dir) if dist.is_main else None
        if self.book is not None:
            self._open_book(ckpt_path, ckpt, len(records), listing)

    def run(self) -> Path:
        """Train until ``train.epochs`` (or ``train.max_steps``); returns the run folder."""
        status = "finished"
        max_steps = self.cfg.train.max_steps
        if max_steps and self.prog.step >= max_steps:
            return self._finish(f"stopped at train.max_steps={max_steps}")
        for epoch in range(self.prog.epoch, self.cfg.train.epochs):
            t0 = time.perf_counter()
            seen, stopped = self._epoch(epoch)
            if stopped:
                status = f"stopped at train.max_steps={max_steps}"
            if self.prog.epoch_step < self.steps:  # stopped inside the epoch: keep its position for a resume
                self._save(self.run_dir.last)
                self._write(f"{status} (epoch {epoch + 1}, step {self.prog.epoch_step}/{self.steps}); last.pt saved")
                break
            self._end_epoch(epoch, seen, time.perf_counter() - t0)
            if stopped:
                break
        return self._finish(status)

    # one epoch ------------------------------------------------------------------------------
    def _epoch(self, epoch: int) -> tuple[int, bool]:
        """Steps through the rest of ``epoch``; returns the samples seen and whether max_steps hit."""
        cfg, prog, book = self.cfg.train, self.prog, self.book
        start_epoch(self.loader, epoch, skip_batches=prog.epoch_step)
        self.net.train()
        per_step = cfg.batch_size * self.dist.world_size
        seen, others = 0, []
        with _progress_bar(self.dist.is_main) as bar:
            task = bar.add_task(f"epoch {epoch + 1}/{cfg.epochs}", total=self.steps * per_step,
                                completed=prog.epoch_step * per_step, postfix="") if bar else None
            for batch in self.loader:
                if book is not None:
                    book.add_failures(batch.failures)
                else:
                    others += batch.failures
                loss, correct, n = self._step(batch)
                prog.step += 1
                prog.epoch_step += 1
                seen += per_step
                for key, v in (("loss", loss * n), ("correct", correct), ("count", n)):
                    prog.running[key] += v
                if prog.step % cfg.log_every == 0:
                    self._log_step(loss, correct / n)
                if bar:
                    bar.update(task, advance=per_step, postfix=f"loss {loss:.3f}")
                if cfg.checkpoint_every and prog.step % cfg.checkpoint_every == 0:
                    self._save(self.run_dir.last)
                if cfg.max_steps and prog.step >= cfg.max_steps:
                    self._gather_failures(others)
                    return seen, True
        self._gather_failures(others)
        return seen, False

    def _step(self, batch: Any) -> tuple[float, float, int]:
        bf16 = self.cfg.train.precision == "bf16"
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            out = self.objective.loss(self.net, batch.to(self.device))
        self.optimizer.zero_grad(set_to_none=True)
        out.loss.backward()
        self.optimizer.step()
        self.scheduler.step()
        return float(out.loss.item()), out.correct, out.count

    def _end_epoch(self, epoch: int, seen: int, seconds: float) -> None:
        """Epoch statistics, validation when due, ``last.pt`` (and ``best.pt``), metrics files."""
        prog, cfg = self.prog, self.cfg
        loss_sum, correct, count = self.dist.all_sum([prog.running[k] for k in ("loss", "correct", "count")],
                                                     self.device)
        record = {"epoch": epoch + 1, "step": prog.step, "loss": loss_sum / max(count, 1),
                  "accuracy": correct / max(count, 1), "lr": self.optimizer.param_groups[0]["lr"],
                  "seconds": seconds, "samples_per_s": seen / max(seconds, 1e-9)}
        prog.epoch, prog.epoch_step = epoch + 1, 0
        prog.running = {"loss": 0.0, "correct": 0.0, "count": 0.0}
        if cfg.train.val_every and ((epoch + 1) % cfg.train.val_every == 0 or epoch + 1 == cfg.train.epochs):
            result = validate(self.model, self.dataset, self.split, cfg, self.device) if self.dist.is_main else None
            record["val"] = self.dist.broadcast(result)  # the others wait for rank 0
        improved = _update_best(prog, record)
        if self.book is not None:
            self.book.epoch_done(record)
            val = {f"val/{k}": v for k, v in (record.get("val") or {}).items() if isinstance(v, float)}
            self.book.scalars(prog.step, {"epoch/loss": record["loss"], "epoch/accuracy": record["accuracy"], **val})
        self._save(self.run_dir.last, *([self.run_dir.best] if improved else []))
        self._write(epoch_line(record))  # after the save: a logged epoch is a durable one
        if improved:
            self._write(f"best {VAL_METRIC} {prog.best['value']:.4f} at epoch {epoch + 1}: best.pt saved")
        self._write_metrics("running")

    # checkpoints, logs ----------------------------------------------------------------------
    def _save(self, *paths: Path) -> None:
        """Checkpoint to ``paths`` (rank 0 writes; every rank hands in its RNG state)."""
        rngs = self.dist.gather(ck.capture_rng())
        if self.book is None:
            return
        p = self.prog
        state = {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                 "scheduler": ck.scheduler_state(self.scheduler), "epoch": p.epoch, "epoch_step": p.epoch_step,
                 "step": p.step, "running": dict(p.running), "best": dict(p.best), "rng": rngs,
                 "config": self.cfg.model_dump(mode="json"), "classes": self.classes.to_dict(),
                 "class_checksum": self.classes.checksum(), "num_classes": self.classes.num_classes,
                 "logbook": self.book.state()}
        for path in paths:
            ck.save_checkpoint(path, state)

    def _restore(self, path: Path, ckpt: dict[str, Any]) -> None:
        ck.load_state(self.model, ckpt["model"], path)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        self.prog = Progress(ckpt["epoch"], ckpt["epoch_step"], ckpt["step"], dict(ckpt["running"]), dict(ckpt["best"]))
        rngs = ckpt["rng"]
        ck.restore_rng(rngs[self.dist.rank] if self.dist.rank < len(rngs) else rngs[0])

    def _open_book(self, ckpt_path: Path | None, ckpt: dict[str, Any] | None, n_train: int,
                   listing: dict[str, Any]) -> None:
        book, cfg, params = self.book, self.cfg, count_parameters(self.model)
        if ckpt is not None:
            book.load_state(ckpt["logbook"])
            book.write(f"resumed from {ckpt_path} at epoch {self.prog.epoch}, step {self.prog.step}")
        book.summary = {
            "run": self.run_dir.name, "dataset": str(self.dataset.root), "protocol": self.split.description,
            "train_scans": n_train, "num_classes": self.classes.num_classes, "parameters": params,
            "epochs": cfg.train.epochs, "steps_per_epoch": self.steps, "batch_size": cfg.train.batch_size,
            "world_size": self.dist.world_size, "device": str(self.device), "listing_problems": listing,
            "class_checksum": self.classes.checksum(), "objective": cfg.train.objective,
            "encoder": cfg.model.encoder, "precision": cfg.train.precision,
            "optimizer": {"kind": cfg.train.optimizer, "fused": bool(self.optimizer.defaults.get("fused"))},
        }
        book.write(f"training {n_train} scans in {self.classes.num_classes} classes, {params:,} parameters "
                   f"({cfg.model.encoder}, {cfg.train.objective}, {cfg.train.precision}), "
                   f"{self.steps} steps/epoch × {cfg.train.epochs} epochs on {self.device} × {self.dist.world_size}")
        if listing["count"]:
            book.write(f"{listing['count']} training scans skipped at listing: {listing['by_kind']}")

    def _write(self, message: str) -> None:
        if self.book is not None:
            self.book.write(message)

    def _write_metrics(self, status: str) -> None:
        if self.book is not None:
            self.book.summary.update({"epochs_done": self.prog.epoch, "steps": self.prog.step})
            self.book.write_metrics(status, self.prog.best)

    def _log_step(self, loss: float, accuracy: float) -> None:
        loss, accuracy = (v / self.dist.world_size for v in self.dist.all_sum([loss, accuracy], self.device))
        if self.book is not None:
            lr = self.optimizer.param_groups[0]["lr"]
            self.book.scalars(self.prog.step, {"train/loss": loss, "train/accuracy": accuracy, "train/lr": lr})
            self.book.write(f"step {self.prog.step}: loss {loss:.4f} accuracy {accuracy:.3f} lr {lr:.3g}")

    def _gather_failures(self, mine: list) -> None:
        """Rank 0 counts the load failures that the other ranks met in this epoch."""
        if not self.dist.enabled:
            return
        gathered = self.dist.gather(mine)
        if self.book is not None:
            for part in gathered[1:]:
                self.book.add_failures(part)

    def _finish(self, status: str) -> Path:
        run, book, prog = self.run_dir, self.book, self.prog
        if book is not None:
            if not run.best.is_file() and run.last.is_file() and prog.epoch_step == 0:
                # no validation score to choose by: the last epoch is the best we can name
                atomic_write_bytes(run.best, run.last.read_bytes())
                prog.best = {"metric": "last epoch (no validation score)", "value": None, "epoch": prog.epoch}
            self._write_metrics(status)
            book.write(f"{status}: epoch {prog.epoch}, step {prog.step}; run folder {run.root}")
            book.close()
        self.dist.barrier()
        return run.root


def _prepare_data(cfg: Config) -> tuple[Any, Any, list, np.ndarray, dict[str, Any]]:
    """Dataset, split and the labelled training scans; scans that failed the listing check are left out."""
    dataset = open_dataset(cfg.data.dataroot)
    try:
        split = make_split(dataset.records, cfg.data.protocol, cfg.data.cell_size, cfg.data.split_unit,
                           cfg.data.holdout_map)
    except ValueError as exc:
        raise ConfigError(cfg.data.dataroot, f"cannot make the {cfg.data.protocol} split: {exc}",
                          "check the data section of the config") from None
    bad = {p.token: p for p in dataset.problems.problems}
    train_records = split.train_records()
    records = [r for r in train_records if r.token not in bad]
    skipped = [bad[r.token] for r in train_records if r.token in bad]
    if not records:
        raise DataError(dataset.root, f"the {cfg.data.protocol} split has no usable training scans "
                        f"({len(train_records)} listed, {len(skipped)} with file problems)",
                        "check the dataset (`placecell stats`) and data.protocol / data.holdout_map")
    listing = problem_summary(ProblemLog(skipped))
    return dataset, split, records, split.classes.class_ids(records), listing


def _make_batches(objective: Any, scans: TrainScans, cfg: Config, dist: distributed.Dist) -> Any:
    """The objective's batch sampler; refuses (naming train.batch_size) one that gives no batch."""
    problem = ""
    try:
        batches = objective.batches(scans.positions, cfg.train.batch_size, dist.world_size, dist.rank, cfg.train.seed)
    except ValueError as exc:
        batches, problem = None, f": {exc}"
    if batches is None or batches.steps == 0:
        raise ConfigError("train.batch_size", f"{cfg.train.batch_size} is too large: the {len(scans)} training scans "
                          f"give no full {objective.name} batch per process ({dist.world_size} processes){problem}",
                          "lower train.batch_size (contrastive: or contrastive.scans_per_place) or use more data")
    return batches


def _open_run(cfg: Config, ckpt_path: Path | None, dist: distributed.Dist) -> RunDir:
    """A resumed run continues in its own folder (config rewritten); a new one gets a fresh folder."""
    if ckpt_path is not None:
        run = find_run(ckpt_path)
        if dist.is_main:
            atomic_write_text(run.config, dump(cfg))
        return run
    root = create_run(cfg.run.runs_dir, cfg.run.name, dump(cfg)).root if dist.is_main else None
    return RunDir(Path(dist.broadcast(str(root) if root else None)))


@contextlib.contextmanager
def _progress_bar(is_main: bool):
    if not is_main:
        yield None
        return
    with make_progress("samples") as bar:
        yield bar


def _update_best(prog: Progress, record: dict[str, Any]) -> bool:
    value = (record.get("val") or {}).get(VAL_METRIC)
    if value is None or not math.isfinite(value):
        return False
    if prog.best and prog.best.get("value") is not None and value <= prog.best["value"]:
        return False
    prog.best = {"metric": VAL_METRIC, "value": float(value), "epoch": record["epoch"], "step": record["step"]}
    return True
