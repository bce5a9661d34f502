"""Registers offbench's environments when Gymnasium is imported, so that
``gym.make("offbench/GridWorld-4x8-v0")`` works in an interpreter that never imports offbench.

Gymnasium 0.26-0.29 loaded the ``gymnasium.envs`` entry points on ``import gymnasium``;
Gymnasium 1.0 removed that loader. offbench installs ``offbench_gym.pth`` into site-packages
(setup.py), whose one line imports this module at interpreter start. A top-level module,
not ``offbench._gym_hook``: importing anything under ``offbench`` runs the package's
``__init__``, which imports Gymnasium and NumPy, and startup must stay free of them. So
this module imports only ``sys`` and puts one finder first on ``sys.meta_path``; it
answers only for ``gymnasium``, runs ``offbench.envs.register_envs()`` once Gymnasium's own
module has executed, and leaves ``sys.meta_path`` as it was. If offbench cannot register,
Gymnasium's import still succeeds and nothing else happens.
"""

# No `from __future__ import annotations`: at run time that statement imports a module too.
import sys

TARGET = "gymnasium"


class GymnasiumHook:
    """A meta-path finder that finds nothing itself: for ``gymnasium`` it borrows the spec
    the other finders return and wraps its loader's ``exec_module``."""

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name != TARGET:
            return None
        uninstall()
        for finder in list(sys.meta_path):
            find_spec = getattr(finder, "find_spec", None)
            spec = find_spec(name, path, target) if find_spec else None
            if spec is not None:
                _wrap(spec.loader)
                return spec
        return None


def _wrap(loader) -> None:
    """Run ``_register`` after ``loader.exec_module``; the loader is left as it was found.

    An instance attribute shadows the method for this one call: the module's ``__loader__``
    stays the real loader (a proxy would fail ``isinstance`` checks). A class used as its
    own loader (built-in and frozen modules) is left alone, as setting it would patch every
    module that class loads.
    """
    exec_module = getattr(loader, "exec_module", None)
    if exec_module is None or isinstance(loader, type):
        return

    def exec_then_register(module):
        try:
            del loader.exec_module
        except AttributeError:
            pass
        exec_module(module)
        _register()

    try:
        loader.exec_module = exec_then_register
    except (AttributeError, TypeError):  # a loader with __slots__: no hook, no harm
        pass


def _register() -> None:
    """``offbench.envs.register_envs()``, unless offbench is already being imported (its
    ``envs`` module registers on import) or cannot be: then nothing."""
    if "offbench" in sys.modules:
        return
    try:
        from offbench.envs import register_envs

        register_envs()
    except Exception:  # Gymnasium's import must never fail because of offbench
        pass


def install() -> None:
    """Put the hook first on ``sys.meta_path``, unless Gymnasium is already imported."""
    if TARGET not in sys.modules and GymnasiumHook not in sys.meta_path:
        sys.meta_path.insert(0, GymnasiumHook)


def uninstall() -> None:
    while GymnasiumHook in sys.meta_path:
        sys.meta_path.remove(GymnasiumHook)


install()
