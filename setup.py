"""Only what pyproject.toml cannot say: install ``offbench_gym.pth`` into site-packages.

Its one line imports ``_offbench_gym_hook`` at interpreter start, so ``gym.make`` finds
offbench's environments without ``import offbench`` (Gymnasium 1.x reads no entry points).
A wheel installs its root-level files into site-packages, so a regular build copies the
.pth into ``build_lib``. ``pip install -e`` (PEP 660) ignores ``build_lib`` and packs the
folder it passes as ``install_lib`` instead, so there it goes into that folder.
"""

from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

PTH_NAME = "offbench_gym.pth"  # sorts after "__editable__.*.pth", which must run first
PTH_LINE = "import _offbench_gym_hook\n"


class BuildPyWithPth(build_py):
    def run(self):
        super().run()
        if self.editable_mode:
            folder = self.get_finalized_command("install").install_lib
        else:
            folder = self.build_lib
        target = Path(folder, PTH_NAME)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(PTH_LINE)


setup(cmdclass={"build_py": BuildPyWithPth})
