"""ForceRFT on Drake (README.md).

Importing the package makes lerobot know the prior's policy type ``force_smolvla`` and its
processor steps (issue 15) without importing lerobot here: lerobot and torch take seconds to
import, and ``forcerft --help``, scenario loading and the other light modules must not pay for
that. Instead, when lerobot's registries are created (or at once, if they already exist), their
dicts are swapped for ones that import ``forcerft_drake.prior.configuration_force_smolvla`` the
first time someone looks up one of this project's names. That module registers the config class
(and through it the processor steps) the ordinary way; lerobot's own plugin discovery reaches it
through the ``lerobot_policy_force_smolvla`` package.
"""

import importlib
import importlib.abc
import sys

_POLICY_TYPE = "force_smolvla"
_STEP_PREFIX = "forcerft_"  # processor_steps.TOOL_DOWN_STEP, BATCH_KEYS_STEP, ...
# lerobot module -> (class, registry attribute, whether a key is ours, the module registering it)
_REGISTRIES = {
    "lerobot.configs.policies": (
        "PreTrainedConfig", "_choice_registry", lambda key: key == _POLICY_TYPE,
        "forcerft_drake.prior.configuration_force_smolvla"),
    "lerobot.processor.pipeline": (
        "ProcessorStepRegistry", "_registry",
        lambda key: isinstance(key, str) and key.startswith(_STEP_PREFIX),
        "forcerft_drake.prior.processor_steps"),
}


class _LoadingRegistry(dict):
    """A registry dict that imports our registering module on a look-up of one of our keys."""

    def __init__(self, entries, ours, module: str):
        super().__init__(entries)
        self._ours = ours
        self._module = module

    def _load(self, key) -> None:
        # Not while that module is being imported: its own registration looks the key up.
        if (self._ours(key) and not dict.__contains__(self, key)
                and self._module not in sys.modules):
            importlib.import_module(self._module)

    def __contains__(self, key) -> bool:
        self._load(key)
        return dict.__contains__(self, key)

    def __missing__(self, key):
        self._load(key)
        if dict.__contains__(self, key):
            return dict.__getitem__(self, key)
        raise KeyError(key)

    def get(self, key, default=None):
        return self[key] if key in self else default


def _install(module) -> None:
    class_name, attribute, ours, registering = _REGISTRIES[module.__name__]
    owner = getattr(module, class_name, None)  # None: a module still being imported
    registry = None if owner is None else owner.__dict__.get(attribute)
    if isinstance(registry, dict) and not isinstance(registry, _LoadingRegistry):
        setattr(owner, attribute, _LoadingRegistry(registry, ours, registering))


class _RegistryHook(importlib.abc.MetaPathFinder):
    """Runs ``_install`` right after one of lerobot's registry modules has executed."""

    def find_spec(self, name, path, target=None):
        if name not in _REGISTRIES:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        loader = spec.loader
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        execute = loader.exec_module

        def exec_module(module):
            execute(module)
            _install(module)

        loader.exec_module = exec_module
        return spec


def _register_with_lerobot() -> None:
    pending = False
    for name in _REGISTRIES:
        if name in sys.modules:
            _install(sys.modules[name])
        else:
            pending = True
    if pending and not any(isinstance(f, _RegistryHook) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegistryHook())


_register_with_lerobot()
