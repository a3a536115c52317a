"""EMG model and gait-event detector on synthetic inputs with known answers, and the EMG of a
short walk read at deferred and immediate calls."""
import numpy as np
import pytest

from esc_testbed.envs.emg import EmgModel
from esc_testbed.envs.environment import build_simulation
from esc_testbed.envs.gait_cycle_objective import GaitCycleObjective
from esc_testbed.envs.gait_events import GaitEventDetector
from esc_testbed.scenarios.config import load_scenario

RATE_HZ = 500.0


def test_raw_emg_envelope_is_mvc_normalised_activation():
    model = EmgModel(3, RATE_HZ, np.random.default_rng(0), "raw", noise_ratio=0.05)
    activation = np.tile([0.1, 0.5, 1.0], (int(4 * RATE_HZ), 1))
    envelope = model.update(activation)[int(RATE_HZ):]  # after the filter settles
    assert envelope.mean(axis=0) == pytest.approx([0.1, 0.5, 1.0], abs=0.03)
    assert np.all(envelope.std(axis=0) > 0.01)  # noisy, as real EMG is


def test_emg_is_seeded():
    activation = np.full((200, 2), 0.3)
    first = EmgModel(2, RATE_HZ, np.random.default_rng(7)).update(activation)
    second = EmgModel(2, RATE_HZ, np.random.default_rng(7)).update(activation)
    np.testing.assert_array_equal(first, second)


def test_cutoff_above_nyquist_is_refused():
    with pytest.raises(ValueError, match="envelope_cutoff_hz"):
        EmgModel(1, 40.0, np.random.default_rng(0), envelope_cutoff_hz=25.0)


def test_gait_events_from_a_periodic_force():
    """Stance 0.65 of a 1.1-s stride, right and left half a stride apart."""
    weight = 735.0
    detector = GaitEventDetector(weight)
    stride_s, stance = 1.1, 0.65
    events = []
    for t in np.arange(0.0, 11.0, 1 / RATE_HZ):
        forces = [weight if ((t - offset) % stride_s) / stride_s < stance else 0.0
                  for offset in (0.0, stride_s / 2)]
        events += detector.update(t, forces)
    right = [e for e in events if e.leg == "right" and e.kind == "heel_strike"]
    assert len(right) == 10
    assert np.diff([e.time for e in right]) == pytest.approx(stride_s, abs=2 / RATE_HZ)
    assert right[-1].stride == 9
    toe_offs = [e for e in events if e.leg == "right" and e.kind == "toe_off"]
    stance_s = np.array([o.time for o in toe_offs[:5]]) - np.array([h.time for h in right[:5]])
    assert stance_s / stride_s == pytest.approx(stance, abs=0.01)
    assert detector.phase(11.0)[0] == pytest.approx((11.0 % stride_s) / stride_s, abs=0.01)


def test_contact_chatter_does_not_split_a_stance():
    """Single-tick drop-outs mid-stance and blips mid-swing (MuJoCo contact chatter) are not
    events; the real heel strikes are stamped where the force first crossed the threshold."""
    weight = 735.0
    detector = GaitEventDetector(weight)
    stride_s, stance, dt = 1.0, 0.6, 0.004
    events = []
    for k in range(int(6.0 / dt)):
        t = k * dt
        phase = (t % stride_s) / stride_s
        force = weight if phase < stance else 0.0
        if abs(phase - 0.30) < dt / 2 or abs(phase - 0.31) < dt / 2:  # two 4-ms drop-outs
            force = 0.0
        if abs(phase - 0.80) < dt / 2:  # a 4-ms scuff in swing
            force = 0.5 * weight
        events += detector.update(t, [force, 0.0])
    strikes = [e.time for e in events if e.kind == "heel_strike"]
    toe_offs = [e.time for e in events if e.kind == "toe_off"]
    assert strikes == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0, 5.0], abs=dt)
    assert toe_offs == pytest.approx([0.6, 1.6, 2.6, 3.6, 4.6, 5.6], abs=dt)


def test_gait_cycle_gets_the_emg_samples_taken_after_its_late_reported_heel_strike():
    objective = GaitCycleObjective(np.array([0]), emg_step_s=0.1)
    objective.heel_strike(0.0, 0)
    for t in (0.0, 0.1, 0.2, 0.3):
        objective.add_sample(t, np.array([1.0 if t < 0.25 else 5.0]))
    cycle = objective.heel_strike(0.25, 1)  # reported at 0.3 s, happened at 0.25 s
    assert cycle.emg_area == pytest.approx(0.3)
    assert objective.heel_strike(0.5, 2).emg_area == pytest.approx(0.5)


def test_deferred_emg_calls_give_what_calls_at_once_give():
    """The runner defers its `update_emg` calls to the end of each logged block. The EMG noise is
    laid out per call, so each deferred call must give what it would have given at once, also
    when another reader (the exo's ESC objective) calls at its own ticks in between."""
    scenario, _ = load_scenario("walk-smoke", [])
    kept, read = {}, {}
    for deferred in (False, True):
        simulation = build_simulation(scenario)
        simulation.keep_emg_envelopes()
        blocks, reads = [], []
        for tick in range(1, 301):
            simulation.tick()
            if tick % 9 == 0:  # the other reader's, which needs its envelope now (first, as in the runner)
                reads.append(simulation.update_emg()[-1].copy())
            if tick % 2 == 0:  # the recorder's ticks
                simulation.update_emg(defer=deferred)
            if tick % 100 == 0:
                blocks.append(simulation.kept_emg_envelopes())
        kept[deferred], read[deferred] = np.concatenate(blocks), np.array(reads)
    assert kept[True].shape == (300, len(simulation.muscle_names))
    np.testing.assert_array_equal(kept[True], kept[False])
    np.testing.assert_array_equal(read[True], read[False])
    assert np.ptp(kept[True], axis=0).min() > 0.0  # a real signal on every channel
