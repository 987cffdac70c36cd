"""Progress of a study: a bar per phase on a terminal, plain log lines otherwise (also in
``run.log``)."""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from ..errors import check_interrupted

log = logging.getLogger("pyidapbc.study")


class Progress:
    """A progress bar on a terminal, plain log lines otherwise."""

    def __init__(self, phase: str, total: int, done: int = 0, unit: str = "gen") -> None:
        self.phase, self.total, self.done = phase, total, done
        self.start = time.perf_counter()
        self.evals = 0
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, desc=phase, unit=unit,
                            dynamic_ncols=True)

    def update(self, row: dict) -> None:
        check_interrupted()  # a Ctrl-C that a library swallowed during the step
        self.done = row["generation"]
        self.evals += row.get("batch", 0)
        # design_status is the inner problem's verdict on its sample, not the certificate's
        shown = {("inner" if k == "design_status" else k[7:]): v for k, v in row.items()
                 if k.startswith("design_")}
        text = " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in shown.items())
        text += f" feasible={row.get('feasible', 0)}"
        elapsed = time.perf_counter() - self.start
        rate = row["evaluations_run"] / elapsed if elapsed > 0 else 0.0
        if self.bar is not None:
            self.bar.set_postfix_str(f"{text} evals/s={rate:.0f}")
            self.bar.update(self.done - self.bar.n)
        else:
            left = self.total - self.done
            per = elapsed / max(1, row["generations_run"])
            # "left", not "eta": eta is the matching residual [section 3.1]
            log.info("%s %d/%d %s evals/s=%.0f failures=%d left=%.0fs", self.phase, self.done,
                     self.total, text, rate, row["failures"], left * per)

    def step(self, done: int, label: str) -> None:
        """Advance a phase counted in items (refinement: designs)."""
        elapsed = time.perf_counter() - self.start
        if self.bar is not None:
            self.bar.set_postfix_str(label)
            self.bar.update(done - self.bar.n)
        elif done < self.total:
            left = f"{elapsed / done * (self.total - done):.0f}s" if done else "?"
            log.info("%s %d/%d %s left=%s", self.phase, done + 1, self.total, label, left)

    def note(self, row: dict) -> None:
        """Refinement progress within a design (called after every SLSQP iteration): the
        plant simulations so far and the best task value, as they are."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"{row['design']} task={row['task']:.4g} "
                                     f"simulations={row['simulations']}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _close_logging() -> None:
    root = logging.getLogger("pyidapbc")
    for h in list(root.handlers):
        root.removeHandler(h)
        h.close()


def _setup_logging(out: Path) -> None:
    root = logging.getLogger("pyidapbc")
    root.setLevel(logging.INFO)
    _close_logging()
    fmt = logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S")
    file_handler = logging.FileHandler(out / "run.log", encoding="utf-8")
    file_handler.setFormatter(fmt)
    console = logging.StreamHandler(sys.stderr)
    console.setFormatter(logging.Formatter("%(message)s"))
    root.addHandler(file_handler)
    root.addHandler(console)


#: The phase a run is in (named when it is interrupted).
