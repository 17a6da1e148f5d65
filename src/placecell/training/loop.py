"""Train the place model: scans → class ids of their cells → masked cross-entropy (the paper,
section 3.5.1).

:func:`train` opens the dataset, makes the protocol's split, labels the training scans with the
class space φ built from them, and runs epochs of augmented batches through the model and the
run's objective (:mod:`placecell.training.objectives`: the paper's masked cross-entropy, or a
triplet loss on the same encoder — the objective picks the batches and computes the loss; the
loop is the same). ``train.precision=bf16`` runs the forward pass under bfloat16 autocast (the
loss in float32). ``train.head=sampled`` moves the class rows out of the model into a sharded,
sampled Partial FC head with its own row optimiser (:mod:`placecell.training.sampled_head`).
``train.snapshot_every`` writes step snapshots and ``train.max_minutes`` stops on a budget of
training-loop time (:mod:`placecell.training.snapshots`). Every epoch it writes ``last.pt``; every
``val_every`` epochs it measures validation Recall@1 (18 m, mean over maps) through
:func:`placecell.evaluation.retrieval.quick_recall` and keeps the best as ``best.pt``. A run resumes
from any of its checkpoints to the same weights an uninterrupted run reaches (CPU, same config; with
a sampled head from ``last.pt``, beside which its shards are kept).

Under ``torchrun`` each process trains on its share of every epoch (DDP); only rank 0 writes.

Example::

    from placecell.config import load_config
    run_dir = train(load_config("lite", ["train.epochs=2"]))
    run_dir = train(load_config(run_dir / "config.yaml", ["train.epochs=4"]), resume=run_dir)
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from placecell.config import Config
from placecell.models import build_model
from placecell.models.trained import load_checkpoint, load_state
from placecell.models.views import make_view
from placecell.runs import atomic_write_bytes
from placecell.training import checkpoint as ck
from placecell.training import distributed
from placecell.training.data import TrainScans, make_loader, start_epoch
from placecell.training.logbook import Logbook, epoch_line
from placecell.training.optim import Optimisers, freeze_batchnorm, freeze_encoder
from placecell.training.progress import (
    RUNNING_ZERO,
    VAL_METRIC,
    Progress,
    progress_bar,
    update_best,
)
from placecell.training.run_book import open_book
from placecell.training.sampled_head import RowTraining
from placecell.training.setup import (
    build_objective,
    make_batches,
    open_run,
    prepare_data,
    seed_everything,
    validate,
)
from placecell.training.snapshots import (
    Clock,
    last_snapshot_step,
    record_snapshot,
    snapshot_path,
    stop_status,
)


def train(cfg: Config, resume: Path | str | None = None) -> Path:
    """Train (or continue training) per ``cfg``; returns the run folder. Under torchrun, every rank
    calls it."""
    dist, device = distributed.setup(cfg.train.device)
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    try:
        return Trainer(cfg, resume, dist, device).run()
    finally:  # leave the caller's process as it was
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)
        distributed.teardown(dist)


class Trainer:
    """One run: data, model, loss, optimiser and schedule set up once; :meth:`run` does the
    epochs."""

    def __init__(
        self, cfg: Config, resume: Path | str | None, dist: distributed.Dist, device: torch.device
    ) -> None:
        self.cfg, self.dist, self.device = cfg, dist, device
        seed_everything(cfg.train)
        self.dataset, self.split, records, labels, listing = prepare_data(cfg)
        # the real classes: what checkpoints store, evaluation checks
        classes = self.classes = self.split.classes
        ckpt_path, ckpt = load_checkpoint(resume) if resume is not None else (None, None)
        if ckpt is not None:
            ck.check_compatible(ckpt_path, ckpt, cfg, classes)

        heads = classes.num_classes if cfg.train.has_decoder else None
        self.model = build_model(cfg.model, heads, seed=cfg.train.seed).to(device)
        if cfg.train.trainable == "embedding":
            freeze_encoder(self.model.encoder)
        self.objective = build_objective(cfg, classes, self.model.embedding_dim).to(device)
        scans = TrainScans(
            self.dataset,
            records,
            labels,
            make_view(cfg.model.resolved(), cfg.augment),
            cfg.train.seed,
        )
        batches = make_batches(self.objective, scans, cfg, dist)
        self.steps = batches.steps
        self.loader = make_loader(scans, batches, cfg.train.workers, device.type == "cuda")
        self.levels = getattr(self.objective, "levels", None)
        self.opt = Optimisers(self.model, self.levels, cfg.train, self.steps)
        sampled = cfg.train.head == "sampled"
        self.rows = RowTraining(self.objective.head, cfg.train, self.steps) if sampled else None
        self.prog = Progress()
        if ckpt is not None:
            self._restore(ckpt_path, ckpt)
        self.clock = Clock(self.prog.train_seconds)
        self.net = self.model
        if dist.enabled:
            ids = [device.index] if device.type == "cuda" else None
            self.net = torch.nn.parallel.DistributedDataParallel(self.model, device_ids=ids)
        self.run_dir = open_run(cfg, ckpt_path, dist)
        self._snapped_at = dist.broadcast(
            last_snapshot_step(self.run_dir.root) if dist.is_main else None
        )
        self.book = Logbook(self.run_dir) if dist.is_main else None
        if self.book is not None:
            open_book(self, ckpt_path, ckpt, len(records), listing)

    def run(self) -> Path:
        """Train until ``train.epochs`` (or ``train.max_steps`` / ``max_minutes``); returns the run
        folder."""
        status = "finished"
        stopped = self._stop_reason()
        if stopped:
            if self.prog.step == 0:  # train.max_steps=0: the untrained model is the result
                self._save(self.run_dir.last)
            return self._finish(stopped)
        if self.cfg.train.snapshot_every and self.prog.step == 0 and self._snapped_at is None:
            self._snapshot()  # step 0: the untrained model starts every curve
        for epoch in range(self.prog.epoch, self.cfg.train.epochs):
            t0 = time.perf_counter()
            seen, stopped = self._epoch(epoch)
            status = stopped or status
            if self.prog.epoch_step < self.steps:  # stopped inside: keep the place for a resume
                self._save(self.run_dir.last)
                self._write(
                    f"{status} (epoch {epoch + 1}, step {self.prog.epoch_step}/{self.steps}); "
                    "last.pt saved"
                )
                break
            self._end_epoch(epoch, seen, time.perf_counter() - t0)
            if stopped:
                break
        return self._finish(status)

    # one epoch ------------------------------------------------------------------------------
    def _epoch(self, epoch: int) -> tuple[int, str | None]:
        """Steps through the rest of ``epoch``; returns the samples seen and why it stopped early,
        if it did."""
        cfg, prog, book = self.cfg.train, self.prog, self.book
        start_epoch(self.loader, epoch, skip_batches=prog.epoch_step)
        self.net.train()
        if cfg.batchnorm == "frozen" or cfg.trainable == "embedding":
            freeze_batchnorm(self.net)
        per_step = cfg.batch_size * self.dist.world_size
        seen, others = 0, []
        self.clock.resume()  # from here: steps and data loading count, checkpoint writes do not
        with progress_bar(self.dist.is_main) as bar:
            task = bar and bar.add_task(
                f"epoch {epoch + 1}/{cfg.epochs}",
                total=self.steps * per_step,
                completed=prog.epoch_step * per_step,
                postfix="",
            )
            for batch in self.loader:
                if book is not None:
                    book.add_failures(batch.failures)
                else:
                    others += batch.failures
                loss, correct, n, fine = self._step(batch)
                prog.step += 1
                prog.epoch_step += 1
                prog.train_seconds = self.clock.lap()
                seen += per_step
                sums = {"loss": loss * n, "correct": correct, "count": n, "fine": (fine or 0) * n}
                for key, v in sums.items():
                    prog.running[key] = prog.running.get(key, 0.0) + v
                if prog.step % cfg.log_every == 0:
                    self._log_step(loss, correct / n)
                if bar:
                    bar.update(task, advance=per_step, postfix=f"loss {loss:.3f}")
                if cfg.checkpoint_every and prog.step % cfg.checkpoint_every == 0:
                    self._save(self.run_dir.last)
                if cfg.snapshot_every and prog.step % cfg.snapshot_every == 0:
                    self._snapshot()
                stopped = self._stop_reason()
                if stopped:
                    self._gather_failures(others)
                    return seen, stopped
                self.clock.resume()
        self._gather_failures(others)
        return seen, None

    def _step(self, batch: Any) -> tuple[float, float, int, float | None]:
        bf16 = self.cfg.train.precision == "bf16"
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            out = self.objective.loss(self.net, batch.to(self.device))
        self.opt.zero_grad()
        out.loss.backward()
        self.opt.step()
        if self.rows is not None:
            self.rows.step()
        return float(out.loss.item()), out.correct, out.count, out.fine

    def _stop_reason(self) -> str | None:
        """Why training stops here (``train.max_steps`` / ``max_minutes`` reached), or None; rank
        0's clock decides."""
        t, prog = self.cfg.train, self.prog
        if t.max_steps is not None and prog.step >= t.max_steps:
            return stop_status("max_steps", t.max_steps)
        if t.max_minutes and self.dist.broadcast(prog.train_seconds) >= 60 * t.max_minutes:
            return stop_status("max_minutes", t.max_minutes)
        return None

    def _end_epoch(self, epoch: int, seen: int, seconds: float) -> None:
        """Epoch statistics, validation when due, ``last.pt`` (and ``best.pt``), metrics files."""
        prog, cfg = self.prog, self.cfg
        loss_sum, correct, count, fine = self.dist.all_sum(
            [prog.running.get(k, 0.0) for k in ("loss", "correct", "count", "fine")], self.device
        )
        record = {
            "epoch": epoch + 1,
            "step": prog.step,
            "loss": loss_sum / max(count, 1),
            "accuracy": correct / max(count, 1),
            "lr": self.opt.lr,
            "seconds": seconds,
            "samples_per_s": seen / max(seconds, 1e-9),
        }
        if getattr(self.objective, "levels", None) is not None:  # classification only
            record["fine_loss"] = fine / max(count, 1)  # the 1 m term alone, against ln C
        prog.epoch, prog.epoch_step = epoch + 1, 0
        prog.running = dict(RUNNING_ZERO)
        if cfg.train.val_every and (
            (epoch + 1) % cfg.train.val_every == 0 or epoch + 1 == cfg.train.epochs
        ):
            result = (
                validate(self.model, self.dataset, self.split, cfg, self.device)
                if self.dist.is_main
                else None
            )
            record["val"] = self.dist.broadcast(result)  # the others wait for rank 0
        improved = update_best(prog, record)
        if self.book is not None:
            self.book.epoch_done(record)
            val = {
                f"val/{k}": v for k, v in (record.get("val") or {}).items() if isinstance(v, float)
            }
            self.book.scalars(
                prog.step,
                {"epoch/loss": record["loss"], "epoch/accuracy": record["accuracy"], **val},
            )
        self._save(self.run_dir.last, *([self.run_dir.best] if improved else []))
        self._write(epoch_line(record))  # after the save: a logged epoch is a durable one
        if improved:
            self._write(
                f"best {VAL_METRIC} {prog.best['value']:.4f} at epoch {epoch + 1}: best.pt saved"
            )
        self._write_metrics("running")

    # checkpoints, logs ----------------------------------------------------------------------
    def _save(self, *paths: Path) -> None:
        """Checkpoint to ``paths`` (rank 0 writes; every rank hands in its RNG state). Beside
        ``last.pt`` every rank writes its shard of a sampled head first."""
        p, last = self.prog, self.run_dir.last
        shard = self.rows is not None and last in paths
        head = self.rows.save_shard(last.parent, p.step) if shard else None
        rngs = self.dist.gather(ck.capture_rng())  # also: every rank's shard is on disk
        if self.book is None:
            return
        state = {
            "model": self.model.state_dict(),
            **self.opt.state_dict(),
            "epoch": p.epoch,
            "epoch_step": p.epoch_step,
            "step": p.step,
            "running": dict(p.running),
            "best": dict(p.best),
            "rng": rngs,
            "config": self.cfg.model_dump(mode="json"),
            "classes": self.classes.to_dict(),
            "class_checksum": self.classes.checksum(),
            "num_classes": self.classes.num_classes,
            "logbook": self.book.state(),
            "train_seconds": p.train_seconds,
            **({"head": head} if head else {}),
            **({"levels": self.levels.state_dict()} if self.levels is not None else {}),
        }
        for path in paths:
            ck.save_checkpoint(path, state)
        if head is not None:
            RowTraining.prune(last.parent, p.step)

    def _snapshot(self) -> None:
        """``checkpoints/step-<N>.pt`` and its line in ``snapshots.jsonl``
        (:mod:`placecell.training.snapshots`)."""
        p, rel = self.prog, snapshot_path(self.prog.step)
        self._save(self.run_dir.root / rel)
        self._snapped_at = p.step
        if self.book is not None:
            record_snapshot(
                self.run_dir.root,
                {
                    "step": p.step,
                    "epoch": p.epoch + (1 if p.epoch_step else 0),
                    "samples": p.step * self.cfg.train.batch_size * self.dist.world_size,
                    "train_seconds": round(p.train_seconds, 3),
                    "path": rel,
                },
            )

    def _restore(self, path: Path, ckpt: dict[str, Any]) -> None:
        load_state(self.model, ckpt["model"], path)
        self.opt.load_state_dict(ckpt)
        if self.levels is not None:
            self.levels.load_state_dict(ckpt["levels"])
        self.prog = Progress(
            ckpt["epoch"],
            ckpt["epoch_step"],
            ckpt["step"],
            dict(ckpt["running"]),
            dict(ckpt["best"]),
            float(ckpt.get("train_seconds", 0.0)),
        )
        if self.rows is not None:
            self.rows.restore(path, ckpt)
        rngs = ckpt["rng"]
        ck.restore_rng(rngs[self.dist.rank] if self.dist.rank < len(rngs) else rngs[0])

    def _write(self, message: str) -> None:
        if self.book is not None:
            self.book.write(message)

    def _write_metrics(self, status: str) -> None:
        if self.book is not None:
            p = self.prog
            self.book.summary.update(
                {"epochs_done": p.epoch, "steps": p.step, "train_seconds": p.train_seconds}
            )
            self.book.write_metrics(status, self.prog.best)

    def _log_step(self, loss: float, accuracy: float) -> None:
        loss, accuracy = (
            v / self.dist.world_size for v in self.dist.all_sum([loss, accuracy], self.device)
        )
        if self.book is not None:
            lr = self.opt.lr
            self.book.scalars(
                self.prog.step, {"train/loss": loss, "train/accuracy": accuracy, "train/lr": lr}
            )
            self.book.write(
                f"step {self.prog.step}: loss {loss:.4f} accuracy {accuracy:.3f} lr {lr:.3g}"
            )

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
        if self.cfg.train.snapshot_every and self._snapped_at != prog.step:
            self._snapshot()  # the end of training is always a snapshot
        if book is not None:
            if not run.best.is_file() and run.last.is_file() and prog.epoch_step == 0:
                # no validation score to choose by: the last epoch is the best we can name
                atomic_write_bytes(run.best, run.last.read_bytes())
                prog.best = {
                    "metric": "last epoch (no validation score)",
                    "value": None,
                    "epoch": prog.epoch,
                }
            self._write_metrics(status)
            book.write(f"{status}: epoch {prog.epoch}, step {prog.step}; run folder {run.root}")
            book.close()
        self.dist.barrier()
        return run.root
