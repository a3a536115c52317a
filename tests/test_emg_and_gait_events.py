"""EMG model and gait-event detector on synthetic inputs with known answers."""
import numpy as np
import pytest

from esc_testbed.envs.emg import EmgModel
from esc_testbed.envs.gait_events import GaitEventDetector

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
