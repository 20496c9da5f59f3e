"""The procedural walk's gait (hw_mocks.scene.gait): feet that plant, a smooth root, knees and arms
that move as a walker's, measured beside the CMU 131_01 walk measured the same way."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from host_sdk.animation.footskate import detect_plants
from hw_mocks.scene import SkeletonMotion
from hw_mocks.scene.gait import Gait
from hw_mocks.scene.motion import procedural_walk_bvh

SIDES = ("Left", "Right")


@pytest.fixture(scope="module")
def walk():
    return SkeletonMotion.walk()


def _runs(mask):
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _joint(m, side, name):
    return m.positions[:, m.index(side + name)]


def _knee_deg(m, side):
    """(F,) flexion: 0 for a straight leg (hip, knee and ankle in line)."""
    h, k, a = (_joint(m, side, j) for j in ("Hip", "Knee", "Ankle"))
    th, sh = h - k, a - k
    cos = np.sum(th * sh, axis=1) / np.linalg.norm(th, axis=1) / np.linalg.norm(sh, axis=1)
    return 180 - np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _ball_contacts(m, side):
    """The toe joint (the ball of the foot) on the floor: runs of frames, each one footfall (whole:
    none cut by the take's ends)."""
    return [(a, b) for a, b in _runs(_joint(m, side, "Toe")[:, 2] < 1e-6) if a > 0 and b < m.n_frames]


def test_each_stance_foot_stays_on_its_footfall_but_for_its_creep(walk):
    for side in SIDES:
        toe = _joint(walk, side, "Toe")
        contacts = _ball_contacts(walk, side)
        strides = walk.duration * 0.95  # Gait.cadence, ±5 % by seed
        assert 0.9 * strides - 2 <= len(contacts) <= 1.1 * strides
        for a, b in contacts:
            spread = np.linalg.norm(toe[a:b, :2] - toe[a, :2], axis=1).max()
            # a few mm, never more than the stance's creep: the foot is held, not carried
            assert 0.5 * Gait().slide < spread <= Gait().slide + 1e-6, (side, a, spread)
    # with no creep the ball does not move at all while it is down
    still = SkeletonMotion.from_bvh(procedural_walk_bvh(3.0, 120.0, gait=Gait(slide=0.0)), unit_m=1.0)
    for side in SIDES:
        toe = _joint(still, side, "Toe")
        for a, b in _ball_contacts(still, side):
            assert np.abs(toe[a:b] - toe[a]).max() < 1e-6  # the rocker ends within a µm of the floor


def test_the_floor_is_where_the_feet_stand_and_swinging_feet_clear_it(walk):
    assert walk.positions[..., 2].min() == pytest.approx(0.0, abs=1e-12)
    for side in SIDES:
        for j in ("Toe", "Toe_end"):
            z = _joint(walk, side, j)[:, 2]
            down = z < 1e-6
            assert 0.3 < down.mean() < 0.7
        ankle = _joint(walk, side, "Ankle")[:, 2]
        assert ankle.min() == pytest.approx(Gait().ankle_height, abs=1e-6)
        assert 0.08 < ankle.max() - ankle.min() < 0.2  # lifted clear in swing, not stepping high


def test_the_root_moves_as_a_walkers_smoothly(walk):
    dt = walk.frame_time
    root = walk.positions[:, 0]
    v = np.diff(root, axis=0) / dt
    a = np.diff(root, 2, axis=0) / dt ** 2
    jerk = np.diff(a, axis=0) / dt
    speed = np.linalg.norm(v[:, :2], axis=1)
    assert 1.0 < speed.mean() < 1.2 and 0.9 < speed.min()  # 1.1 m/s, a little slower at each mid-stance
    acc = np.linalg.norm(a, axis=1)
    assert 3.0 < acc.max() < 5.0  # a real walk's peak, raw second differences at 120 Hz, no filtering
    # No jolt at heel strike or toe off: the largest jerk is the smooth bob's own, A (2 pi f)^3
    # with f twice the cadence, not the tens of m/s^2 in a frame of a root carried by the stance foot.
    bob = Gait().bob * (2 * np.pi * 2 * 0.95 * 1.05) ** 3
    assert np.linalg.norm(jerk, axis=1).max() < 1.5 * bob
    assert 0.03 < np.ptp(root[:, 2]) < 0.07  # the hips rise and fall by a few cm


def test_knees_flex_through_stance_and_more_in_swing(walk):
    for side in SIDES:
        knee = _knee_deg(walk, side)
        down = np.zeros(walk.n_frames, bool)
        for a, b in _ball_contacts(walk, side):
            down[a:b] = True
            k = knee[a:b]
            assert 10 < k.min() and k.max() - k.min() > 10  # never locked straight, flexing as it bears weight
        assert 50 < knee[~down].max() < 80  # the swinging leg folds to clear the floor


def test_arms_swing_against_their_own_side_leg(walk):
    R0 = walk.rotations[:, 0]
    root = walk.positions[:, 0]

    def forward(p):  # metres ahead of the root in the body's frame (the rest pose faces -Y)
        return -np.einsum("fba,fb->fa", R0, p - root)[:, 1]

    for side in SIDES:
        wrist, ankle = forward(_joint(walk, side, "Wrist")), forward(_joint(walk, side, "Ankle"))
        assert 0.2 < np.ptp(wrist) < 0.7
        assert np.corrcoef(wrist, ankle)[0, 1] < -0.8


def test_a_looping_take_of_whole_laps_replays_without_a_jump(walk):
    step = np.linalg.norm(np.diff(walk.positions[:, :, :], axis=0), axis=2).max(axis=0)  # (J,) largest move
    wrap = np.linalg.norm(walk.positions[0] - walk.positions[-1], axis=1)
    assert np.all(wrap <= 1.2 * step + 1e-3)  # the head's seeded jitter aside, one frame's move


def _gait_figures(m: SkeletonMotion) -> dict:
    """Over the longest run of steady walking (root faster than 0.9 m/s): the root's acceleration
    (Gaussian σ 20 ms, as both clips alike), its rise and fall, each foot's share on the floor
    (heel or ball planted, by the cleanup's own detector) and its swing lift in leg lengths."""
    dt = m.frame_time
    root = gaussian_filter1d(m.positions[:, 0], 0.02 / dt, axis=0, mode="nearest")
    vel = np.gradient(root, dt, axis=0)
    acc = np.linalg.norm(np.gradient(vel, dt, axis=0), axis=1)
    keep = np.linalg.norm(vel[:, :2], axis=1) > 0.9
    keep[:30] = keep[-30:] = False  # the filter's ends
    s, e = max(_runs(keep), key=lambda r: r[1] - r[0])
    fig = {"seconds": (e - s) * dt, "acc_median": float(np.median(acc[s:e])), "acc_peak": float(acc[s:e].max()),
           "rise": float(np.ptp(m.positions[s:e, 0, 2]))}
    for side in SIDES:
        ankle, toe = (_joint(m, side, j) for j in ("Ankle", "Toe"))
        leg = float(np.linalg.norm(m.rest_positions[m.index(side + "Ankle")] - m.rest_positions[m.index(side + "Hip")]))
        down = np.zeros(m.n_frames, bool)
        for p in (ankle, toe):
            for a, b in detect_plants(p, 2, leg, dt):
                down[a:b] = True
        fig[side] = {"stance": float(down[s:e].mean()), "toe_lift": float(np.ptp(toe[s:e, 2]) / leg)}
    return fig


def test_the_walk_against_the_cmu_walk_measured_alike(walk, shared_data):
    cmu = _gait_figures(SkeletonMotion.from_bvh(shared_data / "bvh" / "cmu_131_01_walk.bvh"))
    ours = _gait_figures(walk)
    assert cmu["seconds"] > 1.0  # CMU 131_01 walks steadily for ~1.5 s (frames ~530-710) between other moves
    # Root: typical accelerations alike (CMU 2.9 m/s², ours 3.1); peaks no higher than the captured
    # walk's (CMU 7.5, its capture's wobble; ours 4.3); hips rising and falling a few cm (7.4 / 5.0).
    assert ours["acc_median"] == pytest.approx(cmu["acc_median"], rel=0.3)
    assert 0.4 * cmu["acc_peak"] < ours["acc_peak"] <= cmu["acc_peak"]
    assert 0.5 * cmu["rise"] < ours["rise"] < 1.5 * cmu["rise"]
    for side in SIDES:
        # On the floor, heel or ball, by the plant detector: ours 0.59, CMU 0.38 / 0.48 — its feet
        # skate past the detector's speed thresholds for part of each stance; a real walk's is ~0.6.
        assert cmu[side]["stance"] - 0.05 < ours[side]["stance"] < 0.7
        # The ball lifted in swing: ours 0.11 leg lengths, CMU 0.13 (left), 0.30 (right, a high step)
        assert 0.5 * min(cmu[s]["toe_lift"] for s in SIDES) < ours[side]["toe_lift"] < cmu[side]["toe_lift"]
