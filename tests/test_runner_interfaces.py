"""The runner's declared interfaces (study/interfaces.py) match every implementation and every call site.

Two directions of drift are checked: each concrete class provides every
member its Protocol declares, with a signature the runner's calls fit
(names, positional order, keyword-only-ness, defaults); and every member
the runner's modules use on a device is declared in that device's Protocol.
"""

import ast
import inspect
import typing
from pathlib import Path

import pytest

from study import interfaces
from study.agents import KeyboardSource, OracleAgent, ScriptedSource
from study.audio import NullSink, SoundDeviceSink
from study.clock import RealClock, VirtualClock
from study.display import Display
from study.presentation import FrameSource
from study.ptb_keyboard import PtbKeyboardSource
from study.rig_check import PatternFrames

ROOT = Path(__file__).resolve().parents[1]

#: Where the simulation's agent may live (study/ or the wisar.simulation package): the first that has it.

# typing's own machinery in a Protocol's namespace, not members the runner uses
_NOT_MEMBERS = {"__init__", "__subclasshook__", "__class_getitem__", "__init_subclass__", "__protocol_attrs__",
                "__non_callable_proto_members__", "__abstractmethods__", "__parameters__", "__orig_bases__"}


class _Data:
    """A Protocol's data member: its annotation, evaluated."""

    def __init__(self, kind):
        self.kind = kind


def protocol_members(proto) -> dict[str, object]:
    """Name -> declared object (function, property, or :class:`_Data` for a data member), bases included."""
    members: dict[str, object] = {}
    hints = typing.get_type_hints(proto)
    for cls in reversed(proto.__mro__):
        if cls in (object, typing.Protocol, typing.Generic) or not getattr(cls, "_is_protocol", False):
            continue
        for name in cls.__dict__.get("__annotations__", {}):
            members[name] = _Data(hints[name])
        for name, value in cls.__dict__.items():
            if name in _NOT_MEMBERS or (name.startswith("_") and not (name.startswith("__") and callable(value))):
                continue
            if callable(value) or isinstance(value, property):
                members[name] = value
    return members


def _signature_problems(name: str, declared, actual) -> list[str]:
    """Why calls written against ``declared`` (a Protocol's function) could fail on ``actual``."""
    want = list(inspect.signature(declared).parameters.values())[1:]  # without self
    have = list(inspect.signature(actual).parameters.values())[1:]
    P = inspect.Parameter
    problems = []
    have_pos = [p for p in have if p.kind in (P.POSITIONAL_ONLY, P.POSITIONAL_OR_KEYWORD)]
    have_by_name = {p.name: p for p in have}
    var_pos = any(p.kind == P.VAR_POSITIONAL for p in have)
    var_kw = any(p.kind == P.VAR_KEYWORD for p in have)
    want_pos = [p for p in want if p.kind in (P.POSITIONAL_ONLY, P.POSITIONAL_OR_KEYWORD)]
    for i, p in enumerate(want_pos):
        if i >= len(have_pos):
            if not var_pos:
                problems.append(f"{name}: takes no positional parameter {p.name!r}")
            continue
        if have_pos[i].name != p.name:
            problems.append(f"{name}: positional parameter {i + 1} is {have_pos[i].name!r}, declared {p.name!r}")
        if p.default is not P.empty and have_pos[i].default is P.empty:
            problems.append(f"{name}: {p.name!r} has no default, the Protocol's has one")
    for p in want:
        if p.kind == P.KEYWORD_ONLY:
            got = have_by_name.get(p.name)
            if got is None or got.kind not in (P.KEYWORD_ONLY, P.POSITIONAL_OR_KEYWORD):
                if not var_kw:
                    problems.append(f"{name}: no keyword parameter {p.name!r}")
            elif p.default is not P.empty and got.default is P.empty:
                problems.append(f"{name}: {p.name!r} has no default, the Protocol's has one")
        elif p.kind == P.VAR_POSITIONAL and not var_pos:
            problems.append(f"{name}: does not take *{p.name}")
        elif p.kind == P.VAR_KEYWORD and not var_kw:
            problems.append(f"{name}: does not take **{p.name}")
    declared_names = {p.name for p in want}
    for i, p in enumerate(have):
        extra = p.name not in declared_names and p.kind not in (P.VAR_POSITIONAL, P.VAR_KEYWORD)
        if extra and p.default is P.empty and not (p.kind != P.KEYWORD_ONLY and i < len(want_pos)):
            problems.append(f"{name}: extra parameter {p.name!r} has no default (the runner never passes it)")
    return problems


def conformance_problems(obj, proto) -> list[str]:
    """Every way ``obj`` falls short of ``proto``: missing members, wrong kinds, incompatible signatures."""
    problems = []
    for name, declared in protocol_members(proto).items():
        if not hasattr(obj, name):
            problems.append(f"{name}: missing")
            continue
        actual = inspect.getattr_static(obj, name)
        if isinstance(declared, property):
            if callable(getattr(obj, name)):
                problems.append(f"{name}: is a method, declared a property")
        elif callable(declared):
            impl = getattr(type(obj), name, None)
            if not callable(impl) or isinstance(actual, (staticmethod, classmethod)):
                problems.append(f"{name}: not a method")
                continue
            problems += _signature_problems(name, declared, impl)
        else:  # a data member: its value has the declared type
            kind = typing.get_origin(declared.kind) or declared.kind
            if not isinstance(getattr(obj, name), kind):
                problems.append(f"{name}: is {getattr(obj, name)!r}, declared {declared.kind}")
    return problems


def _model_agent_class():
    from wisar.simulation.agent import ModelAgent

    return ModelAgent


@pytest.fixture(scope="module")
def display():
    d = Display(size=(96, 64))
    yield d
    d.close()


def _implementations(display):
    clock = VirtualClock()
    ptb = object.__new__(PtbKeyboardSource)  # opening it needs an X server with keyboards; its members are its class's
    frame_source = object.__new__(FrameSource)  # opening it needs videos and starts threads
    return [
        (interfaces.InputSource, KeyboardSource(display)),
        (interfaces.InputSource, ScriptedSource(OracleAgent(), display=display)),
        (interfaces.InputSource, ptb),
        (interfaces.ToneSink, NullSink(now=clock.now)),
        (interfaces.ToneSink, SoundDeviceSink(now=clock.now)),  # opens no device before start()
        (interfaces.Display, display),
        (interfaces.Clock, RealClock()),
        (interfaces.Clock, clock),
        (interfaces.Agent, OracleAgent()),
        (interfaces.Agent, _model_agent_class()(run=1, seed=0)),
        (interfaces.Frames, frame_source),
        (interfaces.Frames, PatternFrames((32, 24), n_frames=2)),
    ]


def test_every_implementation_provides_every_member_its_protocol_declares(display):
    found = {}
    for proto, obj in _implementations(display):
        found[f"{type(obj).__name__} as {proto.__name__}"] = conformance_problems(obj, proto)
        assert isinstance(obj, proto), type(obj).__name__
    assert found == {k: [] for k in found}
    assert len(found) == 12
    # every input source also serves the presentation loop's narrower interface
    assert all(isinstance(obj, interfaces.KeySource) for p, obj in _implementations(display)
               if p is interfaces.InputSource)


def test_the_conformance_check_catches_a_missing_hook_a_renamed_parameter_and_a_lost_default(display):
    class Broken(KeyboardSource):
        keyboard = 3  # declared str

        def poll(self, t):  # declared poll(now_s)
            return []

        def hold_until(self, t_s, why):  # an extra parameter the runner never passes
            pass

    Broken.on_number = None  # a hook gone (None is not callable)

    class NoDefault(Display):
        def poll_keys(self, t_s, *, uncertainty_s):  # the Protocol's has a default
            return []

    problems = conformance_problems(Broken(display), interfaces.InputSource)
    assert sorted(problems) == sorted([
        "keyboard: is 3, declared <class 'str'>",
        "poll: positional parameter 1 is 't', declared 'now_s'",
        "hold_until: extra parameter 'why' has no default (the runner never passes it)",
        "on_number: not a method"])
    nd = object.__new__(NoDefault)
    nd.size, nd.driver, nd.framebuffer_acceleration = (96, 64), "dummy", "0"
    assert conformance_problems(nd, interfaces.Display) == [
        "poll_keys: 'uncertainty_s' has no default, the Protocol's has one"]

    class Partial:
        def poll(self, now_s):
            return []

    assert conformance_problems(Partial(), interfaces.KeySource) == ["next_due_s: missing"]
    assert not isinstance(Partial(), interfaces.KeySource)


def test_input_source_declares_the_eleven_calls_the_runner_makes_and_what_it_reads():
    members = set(protocol_members(interfaces.InputSource))
    calls = {"poll", "next_due_s", "stuck", "on_text_screen", "on_form_item", "on_repeat_offer", "on_video",
             "on_video_start", "on_video_end", "on_post_video", "on_number"}
    assert members == calls | {"keyboard", "hold_until", "close"}
    assert set(protocol_members(interfaces.KeySource)) == {"poll", "next_due_s"}


# which names hold which device in the runner's modules (attribute receivers, as written there)
RECEIVERS = {
    "study/session.py": {"self.source": interfaces.InputSource, "self.sink": interfaces.ToneSink,
                         "self.display": interfaces.Display, "self.clock": interfaces.Clock,
                         "self.agent": interfaces.Agent},
    "study/presentation.py": {"keys": interfaces.KeySource, "sink": interfaces.ToneSink,
                              "display": interfaces.Display, "clock": interfaces.Clock,
                              "frames": interfaces.Frames},
    "study/rig_check.py": {"display": interfaces.Display, "keys": interfaces.KeySource, "clock": interfaces.Clock},
    "study/agents.py": {"self.agent": interfaces.Agent, "self._display": interfaces.Display},
    "study/ptb_keyboard.py": {"self._display": interfaces.Display, "self._clock": interfaces.Clock},
}

# what the callers do to objects they built themselves, beyond the interface (not runner calls)
OWN_OBJECTS = {("study/presentation.py", "frames", "close"), ("study/rig_check.py", "frames", "close")}


def _uses(path: str, receivers: dict) -> set[tuple[str, str]]:
    tree = ast.parse((ROOT / path).read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and not (isinstance(node.ctx, ast.Store)):
            base = ast.unparse(node.value)
            if base in receivers:
                out.add((base, node.attr))
    return out


def test_every_member_the_runner_uses_on_a_device_is_declared_in_its_protocol():
    undeclared = []
    seen = 0
    for path, receivers in RECEIVERS.items():
        for base, attr in sorted(_uses(path, receivers)):
            seen += 1
            if attr not in protocol_members(receivers[base]) and (path, base, attr) not in OWN_OBJECTS:
                undeclared.append(f"{path}: {base}.{attr} is not in {receivers[base].__name__}")
    assert undeclared == []
    assert seen >= 30  # the scan sees the call sites (poll, now, draw_form, schedule_trial, ...)
