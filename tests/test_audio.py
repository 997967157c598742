"""The tone mixer, the null sink, and the sounddevice sink through PortAudio on ALSA's null device.

The sounddevice tests run in a subprocess whose HOME is a temporary folder
holding an ``.asoundrc`` that makes ALSA's default PCM the ``null`` plugin:
PortAudio then drives the real stream callback (not paced in real time, as
the null device swallows samples as fast as they come) without a sound card
and without touching the developer's own ALSA configuration.
"""

import importlib.abc
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from wisar_common.errors import InputError
from study.audio import NullSink, SoundDeviceSink, ToneMixer, open_sink, play_test_tone, tone_shapes
from wisar_common.formats.schedule import ToneConfig

RATE = 48000
REPO = Path(__file__).resolve().parents[1]


def _peak_hz(x: np.ndarray, rate: float) -> float:
    """Frequency of the largest FFT peak, zero-padded to 1 Hz bins, refined by parabolic interpolation."""
    n = int(rate)
    spec = np.abs(np.fft.rfft(x, n))
    k = int(np.argmax(spec))
    a, b, c = np.log(spec[k - 1:k + 2])
    return (k + 0.5 * (a - c) / (a - 2 * b + c)) * rate / n


def _mixer(channels=2):
    return ToneMixer(RATE, tone_shapes(ToneConfig()), channels=channels)


# -- ToneMixer ----------------------------------------------------------------------------

@pytest.mark.slow
def test_rendering_in_blocks_of_any_size_equals_rendering_all_at_once():
    m = _mixer()
    length = m.tone_length("high")
    # Overlapping tones, two at the same sample, one starting at sample 0, one running past the end.
    for pitch, onset in [("high", 0), ("low", 100), ("high", 9000), ("high", 20000), ("low", 20000),
                         ("low", 31000 + 7), ("high", 40000 - length // 2)]:
        m.add(pitch, onset)
    total = 40000
    whole = m.render(0, total)
    assert whole.dtype == np.float32 and whole.shape == (total, 2)
    assert np.abs(whole).max() > 0.5  # overlaps really add up
    for block in (1, 7, 256, 1024):
        parts = [m.render(s, min(block, total - s)) for s in range(0, total, block)]
        np.testing.assert_array_equal(np.concatenate(parts), whole, err_msg=f"block size {block}")
    # Starting off the grid too.
    np.testing.assert_array_equal(np.concatenate([m.render(5, 1000), m.render(1005, 3)]), whole[5:1008])


def test_each_tone_has_its_pitch_by_fft_starts_at_its_sample_and_has_hann_ramps():
    cfg = ToneConfig()
    for pitch, hz in (("high", cfg.high_hz), ("low", cfg.low_hz)):
        m = _mixer()
        onset = 1234
        m.add(pitch, onset)
        n_tone = m.tone_length(pitch)
        assert n_tone == round(cfg.tone_duration_s * RATE)
        out = m.render(0, onset + n_tone + 500)
        np.testing.assert_array_equal(out[:, 0], out[:, 1])
        x = out[:, 0]
        assert not x[:onset + 1].any()          # silent before, and the first sample is exactly 0
        assert x[onset + 1] != 0
        assert not x[onset + n_tone:].any()    # silent after
        assert _peak_hz(x[onset:onset + n_tone], RATE) == pytest.approx(hz, abs=0.5)
        assert np.abs(x).max() == pytest.approx(cfg.level, rel=1e-3)
        # Envelope = numpy's Hann window over the ramps (0.5 - 0.5 cos).
        n_ramp = round(cfg.ramp_s * RATE)
        carrier = cfg.level * np.sin(2 * np.pi * hz * np.arange(n_tone) / RATE)
        hann = np.hanning(2 * n_ramp + 1)[:n_ramp]
        np.testing.assert_allclose(x[onset:onset + n_ramp], carrier[:n_ramp] * hann, atol=1e-6)
        np.testing.assert_allclose(x[onset + n_tone - n_ramp:onset + n_tone], carrier[-n_ramp:] * hann[::-1],
                                   atol=1e-6)


def test_mixer_reports_onsets_per_block_and_forgets_finished_tones():
    m = _mixer(channels=1)
    m.add("low", 500)
    m.add("high", 100)
    assert m.scheduled == ((100, "high"), (500, "low"))
    assert m.onsets_in(0, 100) == [] and m.onsets_in(100, 400) == [("high", 100)]
    assert m.onsets_in(100, 401) == [("high", 100), ("low", 500)]
    m.forget_before(100 + m.tone_length("high"))
    assert m.scheduled == ((500, "low"),)
    with pytest.raises(InputError, match="pitch: expected one of"):
        m.add("middle", 0)
    assert m.add_s("high", 0.5) == RATE // 2


# -- NullSink ------------------------------------------------------------------------------

def test_null_sink_reports_each_onset_once_when_the_clock_passes_it():
    clock = {"t": 10.0}
    sink = NullSink(now=lambda: clock["t"])
    with sink:
        sched = sink.schedule_trial([{"onset_s": 2.0, "pitch": "low"}, {"onset_s": 1.0, "pitch": "high"}], 10.5)
        assert sched == [("high", 11.5), ("low", 12.5)]
        assert sink.poll_onsets() == []
        clock["t"] = 11.5
        assert sink.poll_onsets() == [("high", 11.5)]
        assert sink.poll_onsets() == []
        clock["t"] = 20.0
        assert sink.poll_onsets() == [("low", 12.5)]
        sink.schedule_trial([{"onset_s": 1.0, "pitch": "high"}], 30.0)
        sink.cancel()
        clock["t"] = 40.0
        assert sink.poll_onsets() == []
    assert sink.name == "none" and len(sink.history) == 2
    with pytest.raises(InputError, match=r"tones\[0\]: expected"):
        sink.schedule_trial([{"onset_s": 1.0, "pitch": "middle"}], 0.0)


def test_audio_none_needs_no_sounddevice_and_the_rig_check_reports_zero_error(monkeypatch):
    _block_sounddevice(monkeypatch, OSError("PortAudio library not found"))
    t = {"now": 0.0}

    def fake_now():  # a clock that moves on each reading, so the check finishes at once
        t["now"] += 0.01
        return t["now"]

    report = play_test_tone("none", now=fake_now)
    assert report["sink"] == "none" and report["missing"] == []
    assert [x["pitch"] for x in report["tones"]] == ["high", "low"]
    assert all(x["error_ms"] == 0 for x in report["tones"])


# -- SoundDeviceSink's callback logic, on a simulated paced device -------------------------

def test_callback_places_tones_on_samples_that_map_back_to_their_session_times():
    rng = np.random.default_rng(1)
    sink = SoundDeviceSink(now=lambda: 0.0, horizon_s=0.1)
    sink._prepare(RATE)
    # Session clock = PortAudio clock + offset, with a wall-clock-sized PortAudio time base.
    sink.offset_s = -1.797e9 + 0.123456
    dac0 = 1.797e9 + 5.0
    tones = [{"onset_s": 0.5, "pitch": "high"}, {"onset_s": 0.9, "pitch": "low"}, {"onset_s": 1.37, "pitch": "high"}]
    video_start_s = 5.2
    sink._commands.put([(video_start_s + t["onset_s"], t["pitch"]) for t in tones])
    s, chunks = 0, []
    while s < 3 * RATE:
        n = int(rng.integers(1, 800))
        out = np.empty((n, 2), np.float32)
        sink._process_block(out, n, dac0 + s / RATE)  # a paced device: DAC time advances with the samples
        chunks.append(out)
        s += n
    played = sink.poll_onsets()
    assert [p for p, _ in played] == ["high", "low", "high"]
    session_dac0 = dac0 + sink.offset_s
    for (pitch, logged), tone, rec in zip(played, tones, sink.history):
        want = video_start_s + tone["onset_s"]
        assert logged == pytest.approx(want, abs=0.5 / RATE + 1e-6)
        assert rec.onset_sample == round((want - session_dac0) * RATE)
        assert rec.scheduled_session_s == want
    # The samples are the offline mixer's at those onsets.
    ref = _mixer()
    for rec in sink.history:
        ref.add(rec.pitch, rec.onset_sample)
    np.testing.assert_array_equal(np.concatenate(chunks), ref.render(0, s))


def test_a_late_tone_starts_at_the_next_block_and_cancel_silences_the_trial():
    sink = SoundDeviceSink(now=lambda: 0.0)
    sink._prepare(RATE)
    sink.offset_s = 0.0
    out = np.empty((256, 2), np.float32)
    sink._process_block(out, 256, 10.0)
    sink._commands.put([(9.0, "high")])  # one second in the past
    sink._process_block(out, 256, 10.0 + 256 / RATE)
    ((pitch, logged),) = sink.poll_onsets()
    rec = sink.history[-1]
    assert pitch == "high" and logged == rec.onset_session_s
    assert rec.onset_sample == 256 and rec.onset_session_s == pytest.approx(10.0 + 256 / RATE)
    assert out.any()
    sink._commands.put([(10.02, "low")])
    sink.cancel()
    for k in range(2, 200):
        sink._process_block(out, 256, 10.0 + k * 256 / RATE)
        assert not out.any()
    assert sink.poll_onsets() == []


def test_zero_dac_time_falls_back_to_current_time_plus_latency():
    sink = SoundDeviceSink(now=lambda: 0.0)
    sink._prepare(RATE)
    sink.offset_s = 0.0
    sink.output_latency_s = 0.02
    sink._commands.put([(100.03, "high")])
    out = np.empty((RATE // 10, 2), np.float32)
    status = SimpleNamespace(output_underflow=False)
    sink._callback(out, RATE // 10, SimpleNamespace(outputBufferDacTime=0.0, currentTime=100.0), status)
    ((pitch, logged),) = sink.poll_onsets()
    assert logged == pytest.approx(100.03, abs=1 / RATE)
    assert sink.history[0].block_dac_stream_s == pytest.approx(100.02)


class _FakeTime:
    """``time.monotonic`` and ``time.sleep`` of study.audio on a clock that only sleep (or the test) advances."""

    def __init__(self):
        self.t = 1000.0
        self.slept = []

    def monotonic(self):
        return self.t

    def sleep(self, s):
        self.slept.append(s)
        self.t += s


def _paced_sink(monkeypatch):
    """A sink whose callback runs on :class:`_FakeTime` (no device), allowed 50 ms ahead of real time."""
    import study.audio as audio

    fake = _FakeTime()
    monkeypatch.setattr(audio, "time", fake)
    sink = SoundDeviceSink(now=lambda: fake.t)
    sink._prepare(RATE)
    sink.offset_s = 0.0
    sink.pace_lead_s = 0.05
    return sink, fake


def _blocks(sink, n_blocks, block, *, device_s_per_block, fake):
    out = np.empty((block, 2), np.float32)
    status = SimpleNamespace(output_underflow=False)
    for _ in range(n_blocks):
        sink._callback(out, block, SimpleNamespace(outputBufferDacTime=fake.t, currentTime=fake.t), status)
        fake.t += device_s_per_block


@pytest.mark.parametrize("device", ["never_blocks", "sound_card"])
def test_a_device_that_never_blocks_is_paced_to_real_time_and_a_sound_card_never_waits(monkeypatch, device):
    sink, fake = _paced_sink(monkeypatch)
    block = 480
    # ALSA's null device: PortAudio calls back at once, again and again; a sound card: once per block's time
    per_block = 0.0 if device == "never_blocks" else block / RATE
    start = fake.t
    _blocks(sink, 1000, block, device_s_per_block=per_block, fake=fake)
    audio_s = 1000 * block / RATE
    if device == "never_blocks":
        # the callbacks take as long as the audio they make, less the allowed lead (to one block)
        assert fake.t - start == pytest.approx(audio_s - sink.pace_lead_s, abs=block / RATE)
        assert sink.paced_waits > 900 and sink.describe()["paced_waits"] == sink.paced_waits
    else:
        assert sink.paced_waits == 0 and fake.slept == [] and fake.t - start == pytest.approx(audio_s)


def test_a_device_slower_than_its_rate_is_never_held_back(monkeypatch):
    sink, fake = _paced_sink(monkeypatch)
    _blocks(sink, 2000, 480, device_s_per_block=480 / RATE * 1.001, fake=fake)  # 0.1 % slow
    assert sink.paced_waits == 0


# -- missing PortAudio / no device ----------------------------------------------------------

class _Raise(importlib.abc.MetaPathFinder):
    def __init__(self, exc):
        self.exc = exc

    def find_spec(self, name, path=None, target=None):
        if name == "sounddevice":
            raise self.exc
        return None


def _block_sounddevice(monkeypatch, exc):
    monkeypatch.delitem(sys.modules, "sounddevice", raising=False)
    monkeypatch.setattr(sys, "meta_path", [_Raise(exc)] + sys.meta_path)


def test_missing_portaudio_says_how_to_install_it_or_use_audio_none(monkeypatch):
    # sounddevice raises OSError('PortAudio library not found') when libportaudio is missing.
    _block_sounddevice(monkeypatch, OSError("PortAudio library not found"))
    for mode in ("auto", "sounddevice"):
        with pytest.raises(InputError) as err:
            open_sink(mode, now=lambda: 0.0)
        msg = str(err.value)
        assert "PortAudio library not found" in msg
        assert "apt-get install libportaudio2" in msg and "brew install portaudio" in msg
        assert "--audio none" in msg and "\n" not in msg
    assert isinstance(open_sink("none", now=lambda: 0.0), NullSink)
    with pytest.raises(InputError, match="--audio: expected one of auto, sounddevice, none, got 'alsa'"):
        open_sink("alsa", now=lambda: 0.0)


def test_missing_sounddevice_package_says_pip_install(monkeypatch):
    _block_sounddevice(monkeypatch, ImportError("No module named 'sounddevice'"))
    with pytest.raises(InputError, match="pip install sounddevice"):
        open_sink("auto", now=lambda: 0.0)


# -- through PortAudio itself, in a subprocess on ALSA's null device ------------------------

_PROBE = textwrap.dedent(r"""
    import json, sys, time
    import numpy as np
    from study.audio import open_sink, play_test_tone
    out = sys.argv[1]
    t0 = time.monotonic()
    now = lambda: time.monotonic() - t0
    blocks = []
    def tap(start, dac, block):
        if block.any():
            blocks.append((start, dac, block))
    sink = open_sink("sounddevice", now=now, sample_rate_hz=48000, blocksize=512, tap=tap)
    sink.start()
    t0_stream = now()
    video_start = now() + 0.05
    tones = [{"onset_s": 0.05, "pitch": "high"}, {"onset_s": 0.30, "pitch": "low"},
             {"onset_s": 0.55, "pitch": "high"}]
    scheduled = sink.schedule_trial(tones, video_start)
    got = []
    while len(got) < 3 and now() < 5:
        got += sink.poll_onsets()
        time.sleep(0.002)
    while now() < scheduled[-1][1] + 0.3:  # the last tone (0.2 s) sounds to its end: the stream runs at real time
        time.sleep(0.005)
    # Independent check of the clock offset, after the run.
    pairs = []
    for _ in range(5):
        a = now(); st = sink._stream.time; b = now()
        pairs.append((b - a, 0.5 * (a + b) - st))
    offset_after = min(pairs)[1]
    desc = sink.describe()
    position_s, elapsed_s = sink._next_sample / sink.sample_rate_hz, now() - t0_stream
    sink.close()
    np.savez(out + ".npz", starts=np.array([b[0] for b in blocks]), dacs=np.array([b[1] for b in blocks]),
             data=np.concatenate([b[2] for b in blocks]) if blocks else np.zeros((0, 2), np.float32),
             lengths=np.array([len(b[2]) for b in blocks]))
    check = play_test_tone("sounddevice", sample_rate_hz=48000)
    json.dump({"scheduled": scheduled, "got": got, "offset_s": sink.offset_s, "offset_after": offset_after,
               "history": [h.__dict__ for h in sink.history], "describe": desc, "check": check,
               "horizon_s": sink.horizon_s, "position_s": position_s, "elapsed_s": elapsed_s,
               "pace_lead_s": sink.pace_lead_s}, open(out + ".json", "w"))
""")


def _null_alsa_env(tmp: Path, *, asoundrc: bool) -> dict:
    home = tmp / "home"
    home.mkdir(parents=True, exist_ok=True)
    if asoundrc:
        (home / ".asoundrc").write_text("pcm.!default {\n    type null\n}\n")
    env = dict(os.environ, HOME=str(home), PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("ALSA_CONFIG_PATH", None)
    return env


def _portaudio_or_skip():
    try:
        import sounddevice  # noqa: F401
    except OSError as exc:
        pytest.skip(f"PortAudio not installed ({exc}); apt-get install libportaudio2")


@pytest.fixture(scope="module")
def null_device_run(tmp_path_factory):
    _portaudio_or_skip()
    tmp = tmp_path_factory.mktemp("alsa-null")
    out = tmp / "probe"
    proc = subprocess.run([sys.executable, "-c", _PROBE, str(out)], env=_null_alsa_env(tmp, asoundrc=True),
                          capture_output=True, text=True, timeout=120, cwd=tmp)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(Path(str(out) + ".json").read_text())
    arrays = np.load(str(out) + ".npz")
    return result, arrays


@pytest.mark.slow
def test_real_callback_plays_every_scheduled_tone_once_in_order(null_device_run):
    result, _ = null_device_run
    assert result["describe"]["sink"] == "sounddevice" and result["describe"]["sample_rate_hz"] == 48000
    assert [p for p, _ in result["got"]] == ["high", "low", "high"]
    assert [h["scheduled_session_s"] for h in result["history"]] == [t for _, t in result["scheduled"]]


@pytest.mark.slow
def test_real_callback_output_is_the_mixer_output_at_the_logged_sample_positions(null_device_run):
    result, arrays = null_device_run
    ref = _mixer()
    for h in result["history"]:
        ref.add(h["pitch"], h["onset_sample"])
    data, starts, lengths = arrays["data"], arrays["starts"], arrays["lengths"]
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    for start, n, i0 in zip(starts, lengths, offsets[:-1]):
        np.testing.assert_array_equal(data[i0:i0 + n], ref.render(int(start), int(n)))
    # The non-silent blocks recorded hold every sample of every tone, each at its pitch.
    cfg = ToneConfig()
    n_tone = ref.tone_length("high")
    assert int(lengths.sum()) >= 3 * n_tone
    for h in result["history"]:
        i = np.searchsorted(starts, h["block_start_sample"])
        assert starts[i] == h["block_start_sample"]
        seg = data[offsets[i] + h["onset_sample"] - h["block_start_sample"]:][:n_tone, 0]
        assert len(seg) == n_tone
        hz = cfg.high_hz if h["pitch"] == "high" else cfg.low_hz
        assert _peak_hz(seg, RATE) == pytest.approx(hz, abs=0.5)


@pytest.mark.slow
def test_real_onsets_are_logged_at_their_block_dac_time_mapped_to_the_session_clock(null_device_run):
    result, _ = null_device_run
    # The measured offset agrees with an independent measurement made after the run.
    assert abs(result["offset_s"] - result["offset_after"]) < 0.005
    for (pitch, logged), h in zip(result["got"], result["history"]):
        assert 0 <= h["onset_sample"] - h["block_start_sample"] < 512
        expected = h["block_dac_stream_s"] + (h["onset_sample"] - h["block_start_sample"]) / RATE + result["offset_s"]
        assert logged == pytest.approx(expected, abs=1e-6)
        # ALSA's null device is not paced: it "plays" each tone as soon as it enters the
        # horizon, so the logged onset is early by up to the horizon, never late.
        assert -result["horizon_s"] - 0.02 <= logged - h["scheduled_session_s"] <= 0.02
    logged = [t for _, t in result["got"]]
    assert logged == sorted(logged)


@pytest.mark.slow
def test_on_alsas_null_device_the_stream_runs_at_real_time_not_as_fast_as_the_callback_can(null_device_run):
    result, _ = null_device_run
    # unpaced, PortAudio ran this device at about 177 times real time (8.5 M samples a second at 48 kHz);
    # paced, the stream is never more than its allowed lead (plus a block) ahead of the clock
    assert result["describe"]["paced_waits"] > 0
    assert result["position_s"] <= result["elapsed_s"] + result["pace_lead_s"] + 0.05
    assert result["position_s"] >= 0.5 * result["elapsed_s"]  # and it does run


@pytest.mark.slow
def test_rig_check_plays_both_pitches_through_the_device(null_device_run):
    check = null_device_run[0]["check"]
    assert check["sink"] == "sounddevice" and check["missing"] == []
    assert [(t["pitch"], t["frequency_hz"]) for t in check["tones"]] == [("high", 1200.0), ("low", 400.0)]
    assert check["describe"]["device"] == "default"


@pytest.mark.slow
def test_the_rig_check_measures_the_video_while_the_tones_play_on_the_device(tmp_path):
    from study.rig_check import check_tones

    _portaudio_or_skip()
    env = dict(_null_alsa_env(tmp_path, asoundrc=True), SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    proc = subprocess.run([sys.executable, "-m", "wisar.cli", "run", "--check", "--audio", "auto", "--check-seconds",
                           "2", "--window", "320x240"], env=env, capture_output=True, text=True, timeout=120,
                          cwd=tmp_path)
    assert proc.returncode in (0, 1), proc.stderr
    report = json.loads(proc.stdout)
    tones = report["audio"]
    assert [t["pitch"] for t in tones["tones"]] == [t["pitch"] for t in check_tones(2.0)] and not tones["missing"]
    assert tones["during_video"] == len(tones["tones"]) >= 2  # every tone sounded while frames were timed
    assert tones["describe"]["paced_waits"] > 0  # ALSA's null device never blocks: the callback was paced


_NO_DEVICE = textwrap.dedent(r"""
    import sys
    import sounddevice as sd
    if len(sd.query_devices()) and any(d["max_output_channels"] > 0 for d in sd.query_devices()):
        print("HAS-DEVICES"); sys.exit(0)
    from wisar_common.errors import InputError
    from study.audio import open_sink
    try:
        open_sink("auto", now=lambda: 0.0)
    except InputError as exc:
        print(exc); sys.exit(0)
    print("NO ERROR"); sys.exit(1)
""")


@pytest.mark.slow
def test_no_output_device_is_reported_with_what_portaudio_lists(tmp_path):
    _portaudio_or_skip()
    proc = subprocess.run([sys.executable, "-c", _NO_DEVICE], env=_null_alsa_env(tmp_path, asoundrc=False),
                          capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    if "HAS-DEVICES" in proc.stdout:
        pytest.skip("this machine has a sound card; the no-device path needs one without")
    msg = proc.stdout.strip()
    assert msg.startswith("audio: no default audio output device")
    assert "PortAudio lists: (PortAudio lists no devices at all)" in msg and "--audio none" in msg
