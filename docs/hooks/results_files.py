"""mkdocs hook: serve the committed figures of results/ under assets/results/ without copying them into docs/.

Pages link to them as ``../assets/results/<path under results/>.png``; a figure that is
not in results/ is a broken link, which ``mkdocs build --strict`` fails on.
"""
from __future__ import annotations

import pathlib

from mkdocs.structure.files import File, InclusionLevel

ROOT = pathlib.Path(__file__).resolve().parents[2]


def on_files(files, config):
    for png in sorted((ROOT / "results").rglob("*.png")):
        rel = png.relative_to(ROOT / "results").as_posix()
        files.append(File.generated(config, f"assets/results/{rel}", abs_src_path=str(png),
                                    inclusion=InclusionLevel.NOT_IN_NAV))
    return files
