"""Build hook: the wheel carries the top-level ``conf/`` and ``data/test/`` as ``binpack/conf`` and
``binpack/data/test``.

The repository keeps the Hydra configs and the test sets at its top level (fixed layout), beside
``binpack/``; an installed wheel has no repository, so the build copies both folders into the
package, where :data:`binpack.evaluate.RESOURCE_ROOT` finds them. A build-time copy, rather than a
``package-dir`` mapping of ``conf`` to ``binpack.conf``, keeps ``packages.find`` automatic (a
mapping needs every config folder listed as a package) and leaves editable installs alone: they copy
nothing and read ``conf/`` and ``data/`` from the tree. Everything else is in ``pyproject.toml``.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
RESOURCES = {"conf": "*.yaml", "data/test": "*.npz"}  # folder (from the repository root) -> files


class BuildPyWithResources(build_py):
    """``build_py`` plus copies of :data:`RESOURCES` under ``binpack/`` in the build folder."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        for folder, pattern in RESOURCES.items():
            sources = sorted((ROOT / folder).rglob(pattern))
            if not sources:
                raise FileNotFoundError(f"{ROOT / folder}: no {pattern} files to ship in the wheel")
            for source in sources:
                target = Path(self.build_lib, "binpack", source.relative_to(ROOT))
                self.mkpath(str(target.parent))
                self.copy_file(str(source), str(target))


setup(cmdclass={"build_py": BuildPyWithResources})
