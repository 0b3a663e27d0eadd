"""Plugin registry: one table of built-ins per kind, merged with entry points.

Every plugin is a class with a ``Config`` dataclass, the schema of its params (defaults and
checks in field metadata, like every config section), found the same way. Built-ins are listed
below as ``name -> "module:Class"`` and imported only when asked for; third-party plugins are
found through the entry-point group ``youbotloc.<kind>`` (for example ``youbotloc.camera``)::

    [project.entry-points."youbotloc.camera"]
    mycam = "mypkg.camera:MyCamera"

The kinds:

* devices (``base``, ``arm``, ``camera``, ``sink``): made by :func:`create` as
  ``Plugin(config, ctx)``, ``ctx`` a :class:`DeviceContext`;
* ``network``: the pose network ``train.architecture`` names, with ``train.arch_params`` for
  its ``Config`` (:mod:`youbotloc.model.nets` says what the class provides);
* ``features``: the local-feature kind ``map.features`` names
  (:mod:`youbotloc.localize.features`).

:func:`configure` loads a plugin and checks its params against its ``Config`` with the
file/line/key messages of the YAML parser; :func:`available` says which plugins load here and
why not (a class may say itself with a ``check_available()`` classmethod). A plugin whose
optional SDK is missing raises :class:`~youbotloc.errors.PluginError` naming the extra to
install (``pip install 'youbotloc[ethercat]'``).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import threading
from collections.abc import Callable, Iterable
from typing import Any, Literal, TypeVar, overload

from youbotloc.clock import SIM_EPOCH_NS, Clock, MonotonicClock, VirtualClock
from youbotloc.config import Config, KeyPath, PluginSpec, Source, default_config, parse
from youbotloc.errors import PluginError
from youbotloc.extras import EXTRAS, install_hint
from youbotloc.interfaces import ArmDriver, BaseDriver, Camera, Device, PoseSink

#: the kinds that are devices (made by :func:`create` with a :class:`DeviceContext`)
DEVICE_KINDS = ("base", "arm", "camera", "sink")
#: the interface a device plugin of each kind implements: :func:`load_device` refuses a class
#: that does not subclass it, so no caller needs to ask a device what it can do
DEVICE_INTERFACES: dict[str, type[Device]] = {
    "base": BaseDriver, "arm": ArmDriver, "camera": Camera, "sink": PoseSink}
KINDS = (*DEVICE_KINDS, "network", "features")

#: Built-in plugins. (Base and arm samples from elsewhere, the youBot PC's shim and ROS 2, are
#: ``base``/``arm`` plugins like the drivers.)
BUILTINS: dict[str, dict[str, str]] = {
    "base": {
        "sim": "youbotloc.sim.base:SimBase",
        "tmcl_serial": "youbotloc.drivers.tmcl_base:TmclSerialBase",
        "tmcl_can": "youbotloc.drivers.tmcl_base:TmclCanBase",
        "ethercat": "youbotloc.drivers.ethercat_base:EthercatBase",
        "shim": "youbotloc.drivers.shim:ShimBase",
        "ros2": "youbotloc.drivers.ros2:Ros2Base",
    },
    "arm": {
        "sim": "youbotloc.sim.arm:SimArm",
        "tmcl_serial": "youbotloc.drivers.tmcl_arm:TmclSerialArm",
        "tmcl_can": "youbotloc.drivers.tmcl_arm:TmclCanArm",
        "ethercat": "youbotloc.drivers.ethercat_arm:EthercatArm",
        "shim": "youbotloc.drivers.shim:ShimArm",
        "ros2": "youbotloc.drivers.ros2:Ros2Arm",
    },
    "camera": {
        "sim": "youbotloc.sim.camera:SimCamera",
        "v4l2": "youbotloc.drivers.camera.v4l2:V4l2Camera",
        "replay": "youbotloc.record.replay:ReplayCamera",
    },
    "sink": {
        "jsonl": "youbotloc.infer.sinks:JsonLinesSink",
        "udp": "youbotloc.infer.sinks:UdpSink",
        "ros2": "youbotloc.infer.sinks:Ros2Sink",
    },
    "network": {
        "thesis": "youbotloc.model.nets:ThesisNet",
        "cnn_bn": "youbotloc.model.nets:CnnBnNet",
        "efficientnet_lite0": "youbotloc.model.nets:Lite0Net",
        "hybrid": "youbotloc.model.nets:HybridNet",
    },
    "features": {
        "orb": "youbotloc.localize.features:OrbFeatures",
        "sift": "youbotloc.localize.features:SiftFeatures",
        "akaze": "youbotloc.localize.features:AkazeFeatures",
    },
}

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class NoParams:
    """The ``Config`` of a plugin that takes no params."""


class DeviceContext:
    """What every device plugin gets besides its own params (``Plugin(config, ctx)``), and all
    a device may ask of it:

    * :attr:`clock`: the host clock every local stamp is read on (virtual in a simulation);
    * :attr:`config`: the whole set-up (a driver reads a neighbouring section, such as the arm
      drivers' ``arm_safety``, from here);
    * :meth:`shared` / :meth:`peek`: objects shared between the plugins of one set-up, made
      once under a key: the simulated world (``"sim.world"``), an EtherCAT master
      (``"ethercat:IFACE"``), a shim link (``"shim:HOST:PORT"``), a ROS 2 node
      (``"ros2:NAME"``).

    Every device constructor takes this one type (sinks, which tests also make alone, take it
    or ``None``).

    Args:
        config: the set-up.
        clock: the host clock every local stamp is read on.
    """

    def __init__(self, config: Config | None = None, clock: Clock | None = None) -> None:
        self.config = config or default_config()
        self.clock: Clock = clock or MonotonicClock()
        self._shared: dict[str, Any] = {}
        self._lock = threading.Lock()

    @classmethod
    def for_config(cls, cfg: Config, clock: Clock | None = None) -> DeviceContext:
        """The context for ``cfg``: a virtual clock when every device is simulated and the
        simulation does not run in real time (:func:`uses_virtual_time`), else the host
        monotonic clock (or ``clock`` when given)."""
        if clock is None and uses_virtual_time(cfg):
            clock = VirtualClock(SIM_EPOCH_NS)
        return cls(cfg, clock)

    def shared(self, key: str, factory: Callable[[], T]) -> T:
        """The object stored under ``key``, made by ``factory`` on first use."""
        with self._lock:
            if key not in self._shared:
                self._shared[key] = factory()
            return self._shared[key]  # type: ignore[no-any-return]

    def peek(self, key: str) -> Any:
        """The shared object under ``key`` or ``None``."""
        with self._lock:
            return self._shared.get(key)


def uses_virtual_time(cfg: Config) -> bool:
    """True when base, arm and camera are all ``sim`` and ``sim.realtime`` is false."""
    return (not cfg.sim.realtime
            and all(s.plugin == "sim" for s in (cfg.base, cfg.arm, cfg.camera)))


@dataclasses.dataclass(frozen=True)
class PluginInfo:
    kind: str
    name: str
    target: str
    origin: str  # "builtin" or the distribution name that provides the entry point
    available: bool
    reason: str = ""


def _entry_points(kind: str) -> dict[str, importlib.metadata.EntryPoint]:
    eps = importlib.metadata.entry_points(group=f"youbotloc.{kind}")
    return {ep.name: ep for ep in eps}


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise PluginError(f"unknown plugin kind {kind!r} (kinds: {', '.join(KINDS)})")


def names(kind: str) -> list[str]:
    """Every plugin name known for ``kind`` (built-in first, then entry points)."""
    _check_kind(kind)
    out = list(BUILTINS[kind])
    out += [n for n in _entry_points(kind) if n not in out]
    return out


def _import_target(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    obj: Any = module
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def load(kind: str, name: str) -> type:
    """Import and return the plugin class for ``kind``/``name``."""
    _check_kind(kind)
    eps = _entry_points(kind)
    try:
        if name in BUILTINS[kind]:
            cls = _import_target(BUILTINS[kind][name])
        elif name in eps:
            cls = eps[name].load()
        else:
            known = ", ".join(names(kind)) or "none"
            raise PluginError(f"unknown {kind} plugin {name!r} (available: {known})")
    except PluginError:
        raise
    except ImportError as err:
        hint = getattr(err, "youbotloc_hint", None) or _missing_hint(err)
        raise PluginError(f"{kind} plugin {name!r} cannot be loaded: {err}{hint}") from err
    except AttributeError as err:
        raise PluginError(f"{kind} plugin {name!r} is broken: {err}") from err
    if not isinstance(cls, type):
        raise PluginError(f"{kind} plugin {name!r} is not a class")
    return cls


def _missing_hint(err: ImportError) -> str:
    mod = (err.name or "").split(".")[0]
    if mod not in EXTRAS:
        return ""
    hint = install_hint(mod)
    return f" (install it with: {hint})" if hint.startswith("pip ") else f" ({hint})"


def unavailable(cls: type) -> str | None:
    """Why the plugin class ``cls`` cannot run here (its ``check_available()``), or ``None``.

    Every device has the classmethod (:meth:`youbotloc.interfaces.Device.check_available`);
    a network or a feature kind may leave it out. This is the one place that asks."""
    check = getattr(cls, "check_available", None)  # optional on networks and feature kinds
    return check() if callable(check) else None


@overload
def load_device(kind: Literal["base"], name: str) -> type[BaseDriver]: ...
@overload
def load_device(kind: Literal["arm"], name: str) -> type[ArmDriver]: ...
@overload
def load_device(kind: Literal["camera"], name: str) -> type[Camera]: ...
@overload
def load_device(kind: Literal["sink"], name: str) -> type[PoseSink]: ...
@overload
def load_device(kind: str, name: str) -> type[Device]: ...
def load_device(kind: str, name: str) -> type[Device]:
    """:func:`load` for a device kind, refusing a class that does not implement the kind's
    interface (:data:`DEVICE_INTERFACES`): the one place a plugin's shape is checked.

    Raises:
        PluginError: not a device kind, an unknown or broken plugin, or a class that is not a
            subclass of the kind's interface (a camera must be a
            :class:`~youbotloc.interfaces.Camera`, which declares its events and end of stream).
    """
    if kind not in DEVICE_KINDS:
        raise PluginError(f"{kind!r} is not a device kind (devices: {', '.join(DEVICE_KINDS)})")
    cls = load(kind, name)
    want = DEVICE_INTERFACES[kind]
    if not issubclass(cls, want):
        raise PluginError(f"{kind} plugin {name!r} ({cls.__module__}.{cls.__qualname__}) does "
                          f"not implement {want.__module__}.{want.__qualname__}: subclass it")
    return cls


def available(kind: str) -> list[PluginInfo]:
    """Every plugin of ``kind`` with whether it can be loaded here, and why not."""
    _check_kind(kind)
    eps = _entry_points(kind)
    out = []
    for name in names(kind):
        if name in BUILTINS[kind]:
            target, origin = BUILTINS[kind][name], "builtin"
        else:
            ep = eps[name]
            target = ep.value
            origin = ep.dist.name if ep.dist is not None else "entry point"
        try:
            cls = load_device(kind, name) if kind in DEVICE_KINDS else load(kind, name)
            reason = unavailable(cls)
            out.append(PluginInfo(kind, name, target, origin, reason is None, reason or ""))
        except PluginError as err:
            out.append(PluginInfo(kind, name, target, origin, False, str(err)))
    return out


def plugin_config(cls: type, params: dict[str, Any], src: Source, path: KeyPath) -> Any:
    """Check ``params`` against the plugin's ``Config`` dataclass."""
    schema = getattr(cls, "Config", None)  # the registry's boundary: a plugin may have none
    if schema is None:
        if params:
            raise src.error(path, f"plugin {cls.__name__} takes no params")
        return None
    return parse(schema, params, src, path)


def configure(kind: str, name: str, params: dict[str, Any], src: Source, path: KeyPath = (), *,
              name_key: str = "plugin", params_key: str = "params") -> tuple[type, Any]:
    """Load the plugin a config section names and check its params: ``(class, config)``.

    The section at ``path`` names the plugin under ``name_key`` and holds its params under
    ``params_key`` (``{plugin, params}`` for a device, ``{architecture, arch_params}`` for the
    network of ``train:``). A plugin class may check more with a classmethod
    ``check_config(config, src, path)`` (the hybrid network checks its base network's params
    there), with the same messages.

    Raises:
        ConfigError: naming the file, line and key path: an unknown or broken plugin, or params
            that do not fit its ``Config``.
    """
    try:
        cls = load(kind, name)
    except PluginError as err:
        raise src.error(path + (name_key,), str(err)) from err
    cfg = plugin_config(cls, params, src, path + (params_key,))
    check = getattr(cls, "check_config", None)  # optional hook (the hybrid network has one)
    if callable(check):
        check(cfg, src, path + (params_key,))
    return cls, cfg


def create(kind: str, spec: PluginSpec, ctx: DeviceContext, path: KeyPath | None = None) -> Any:
    """Make the device plugin a config section names, checking its params first.

    Returns:
        the device: an instance of the kind's interface (:data:`DEVICE_INTERFACES`), typed
        ``Any`` so that a caller that made a known plugin may use its own methods.

    Args:
        kind: the device kind (:data:`DEVICE_KINDS`).
        spec: the section (plugin name and params).
        ctx: shared context (clock, config, shared objects).
        path: the key path of the section in the config file, for messages (default ``kind``).

    Raises:
        ConfigError: naming the section: an unknown or broken plugin, params that do not fit
            its ``Config``, or a class that does not implement the kind's interface
            (:func:`load_device`).
    """
    if kind not in DEVICE_KINDS:
        raise PluginError(f"{kind!r} is not a device kind (devices: {', '.join(DEVICE_KINDS)})")
    path = (kind,) if path is None else path
    src = ctx.config.source
    try:
        load_device(kind, spec.plugin)
    except PluginError as err:
        raise src.error(path + ("plugin",), str(err)) from err
    cls, cfg = configure(kind, spec.plugin, spec.params, src, path)
    dev: Device = cls(cfg, ctx)
    return dev


def create_sinks(ctx: DeviceContext) -> list[Any]:
    """Every sink the config lists, in order."""
    return [create("sink", s, ctx, ("sinks", i)) for i, s in enumerate(ctx.config.sinks)]


def describe(kinds: Iterable[str] = KINDS) -> list[PluginInfo]:
    """:func:`available` for several kinds."""
    out: list[PluginInfo] = []
    for k in kinds:
        out += available(k)
    return out
