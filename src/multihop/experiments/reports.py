"""The files of ``multihop reproduce paper``: figures, ``summary.json``, ``summary.md``."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

from ..exceptions import InvalidInputError
from ..io import atomic_write, check_output_path
from ..io.summaries import dumps_json
from .cases import FIGURES
from .computation import FINAL_WINDOW, PaperResult, compute_paper
from .figures import paper_figures

__all__ = ["OUTPUTS", "PNG_DPI", "QUICK_PNG_DPI", "reproduce_paper"]

#: resolution of the PNG files (quick mode: lower)
PNG_DPI, QUICK_PNG_DPI = 200, 72
#: every file reproduce_paper writes in its output folder
OUTPUTS: tuple[str, ...] = (*(f"{f}.{ext}" for f in FIGURES for ext in ("png", "pdf")),
                            "summary.json", "summary.md")


def _table(headers: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown (GitHub pipe) table of preformatted cells, as lines; ``|`` escaped."""
    from tabulate import tabulate

    def esc(cells: list[str]) -> list[str]:
        return [c.replace("|", "\\|") for c in cells]

    return tabulate([esc(r) for r in rows], esc(headers), tablefmt="github",
                    disable_numparse=True).splitlines()


def _markdown(result: PaperResult) -> str:
    s = result.summary()
    st, cert, pc = s["settings"], result.certificate, result.paper_certificate
    certificates = [
        [name, f"{c.rate:.6g}", f"{c.kappa:.6g}", f"{c.gamma_c:.6g}", f"{c.gamma_d:.6g}"]
        for name, c in (("direct (default)", cert), ("paper (reference)", pc))]
    cases = []
    for name, c in result.cases.items():   # the result's floats: inf prints as inf
        fit = c.fit
        rate = "n/a" if math.isnan(fit.rate) else f"{fit.rate:.3f}"
        cases.append([
            name, ", ".join(f"{v:.2e}" for v in c.final_error.values()),
            f"{c.final_stacked:.2e}", f"{rate} ({fit.window[0]:.2f}-{fit.window[1]:.2f})",
            f"{c.d_sup:.3g}, {c.w_sup:.3g}", f"{c.iss_final:.3g}",
            f"{c.iss_margin:.3g}{'' if c.case.within_theorem else ' (outside Thm 1)'}"])
    lines = [
        "# Section V of the paper, reproduced by multihop",
        "",
        f"Scenario `{s['scenario']}`: T = {st['period']:g} s, alpha = {st['rate']:g}, local"
        f" abscissa {st['local_abscissa']:g}, consensus radius {st['consensus_radius']:.6g}"
        f" (`consensus = \"{st['consensus']}\"`), hops l_i = {st['hops']}. Duration"
        f" {st['duration']:g} s{' (quick mode)' if result.quick else ''}.",
        f"x0 = {st['x0']}, xhat0 = 0, seed = {st['seed']} (the paper gives neither x0 nor a"
        " seed: both come from the packaged example's [simulation] section).",
        "",
        "## Certificate (Theorem 1)",
        "",
        "|e(t)| <= kappa e^{-rate t} |e(0)| + gamma_C ||d||inf + gamma_D ||w||inf"
        " (stacked norms).",
        "",
        *_table(["method", "certified rate", "kappa", "gamma_C", "gamma_D"], certificates),
        "",
        f"Requested rate {cert.requested_rate:g}; spectral radius of the monodromy"
        f" {cert.eta:.6g}, eta' = {cert.eta_used:.6g}.",
        "",
        "## Cases",
        "",
        "Final error: mean over the last"
        f" {FINAL_WINDOW:g} s. Fitted rate: least squares of log|e| (stacked) on the window"
        " shown (late half of the part above 10 x the noise floor; floor 0 for the cases"
        " whose error tends to zero). ISS margin: min over t of bound - |e| with the realised"
        " ||d||inf, ||w||inf (>= 0: the bound holds; guaranteed only for the cases within"
        " Theorem 1: jitter and delay lie outside it, the delay acting as an unmodelled"
        " disturbance).",
        "",
        *_table(["case", "final |e_i| per agent", "final stacked", "fitted rate (window s)",
                 "realised d, w", "ISS bound at end", "ISS margin"], cases),
    ]
    lines += ["", "## Figures", ""]
    lines += [f"- `{f}.png`, `{f}.pdf`: {v['shows']}" for f, v in s["figures"].items()]
    if s["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in s["notes"]]
    return "\n".join(lines) + "\n"


def _text_writer(text: str) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        path.write_text(text, encoding="utf-8")

    return write


def _prepare(out_dir: str | os.PathLike[str], force: bool) -> Path:
    out = Path(out_dir)
    parent = out.parent if str(out.parent) else Path(".")
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"output folder {str(out)!r} is a file; give a folder",
                                "output")
    if not out.exists() and not parent.is_dir():
        raise InvalidInputError(
            f"cannot create output folder {str(out)!r}: its parent {str(parent)!r} does not"
            " exist; create it first", "output")
    if out.is_dir():
        for name in OUTPUTS:
            check_output_path(out / name, force=force)
    return out


def reproduce_paper(out_dir: str | os.PathLike[str], *, force: bool = False,
                    quick: bool = False) -> PaperResult:
    """Run Section V of the paper and write Figs. 2-5 and a summary to ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
        Output folder; created if missing (its parent must exist). Receives
        :data:`OUTPUTS`: ``fig2`` ... ``fig5`` as ``.png`` and ``.pdf``,
        ``summary.json`` and ``summary.md``, each written atomically.
    force : bool
        Overwrite existing outputs (otherwise an existing one is an error,
        raised before anything is computed).
    quick : bool
        For tests: a coarser (still rigorous, slightly larger constants)
        certificate grid and low-resolution PNGs. The runs keep their 10 s:
        they cost well under a second, and the late-window checks need them.

    Returns
    -------
    PaperResult
        Trajectories, certificates, per-case figures of merit and the files.

    Raises
    ------
    InvalidInputError
        The parent of ``out_dir`` is missing, ``out_dir`` is a file, or an
        output exists and ``force`` is False.

    Notes
    -----
    See the module notes for the cases, the noise scaling and the figures of
    merit. Known warnings (the paper's defective consensus radius) are kept
    in :attr:`PaperResult.notes` and the summary instead of being emitted.
    Takes about 10 s (about 6 s with ``quick``).

    References
    ----------
    Bertollo et al., Sec. V, Figs. 2-5.
    """
    out = _prepare(out_dir, force)
    result = compute_paper(quick)
    import matplotlib.pyplot as plt

    from ..plotting import save_figure

    out.mkdir(exist_ok=True)
    files: list[Path] = []
    dpi = QUICK_PNG_DPI if quick else PNG_DPI
    for name, fig in paper_figures(result).items():
        try:
            for ext in ("png", "pdf"):
                files.append(save_figure(fig, out / f"{name}.{ext}", force=True,
                                         dpi=dpi if ext == "png" else None))
        finally:
            plt.close(fig)
    done = PaperResult(out, (), result.scenario, result.design, result.certificate,
                       result.paper_certificate, result.cases, quick, result.notes)
    text = dumps_json(done.summary())
    files.append(atomic_write(out / "summary.json", _text_writer(text + "\n")))
    files.append(atomic_write(out / "summary.md", _text_writer(_markdown(done))))
    return PaperResult(out, tuple(files), result.scenario, result.design, result.certificate,
                       result.paper_certificate, result.cases, quick, result.notes)
