"""Link impairments (orchestrator/sim/links.py, orchestrator/spec/hil.py) on a stream of samples, without FMUs."""
import numpy as np
import pytest

from orchestrator.sim.links import LinkImpairments
from orchestrator.errors import ScenarioError
from orchestrator.spec.hil import LinkError, LinkSpec, parse_hil, parse_links
from orchestrator.spec.scenario import Connection

H = 0.1

X = Connection("plant", "x", "controller", "x")
Y = Connection("plant", "y", "controller", "y")


def received(links, conn=X, n=400, sent=None):
    sent = np.arange(n, dtype=float) if sent is None else sent
    return np.array([links.transform(k * H, k, conn, v) for k, v in enumerate(sent)])


@pytest.mark.parametrize("steps", [0, 1, 2, 7])
def test_delay_of_n_steps_shifts_by_exactly_n(steps):
    links = LinkImpairments([LinkSpec("controller.x", delay=steps * H)], H, seed=None)
    got = received(links, n=50)
    sent = np.arange(50.0)
    assert np.array_equal(got[steps:], sent[: 50 - steps])
    assert np.all(got[:steps] == sent[0])  # the first sample is held until the delayed ones arrive
    assert f"{steps} step(s)" in links.notes[0]


def test_delay_is_rounded_to_whole_steps_and_said_so():
    links = LinkImpairments([LinkSpec("controller.x", delay=0.23)], H, seed=None)
    assert np.array_equal(received(links, n=20)[2:], np.arange(18.0))
    assert "delay 0.23 s -> 2 step(s) = 0.2 s" in links.notes[0]


def test_zero_jitter_dropout_and_noise_change_nothing():
    sent = np.random.default_rng(1).normal(size=300)
    plain = received(LinkImpairments([LinkSpec("controller.x", delay=0.3)], H, seed=None), sent=sent)
    zeros = LinkSpec("controller.x", delay=0.3, jitter=0.0, dropout=0.0, noise_std=0.0)
    assert np.array_equal(received(LinkImpairments([zeros], H, seed=5), sent=sent), plain)
    assert np.array_equal(received(LinkImpairments([], H, seed=5), sent=sent), sent)


def test_seeded_run_repeats_exactly_and_seed_matters():
    spec = LinkSpec("controller.x", delay=0.2, jitter=0.3, dropout=0.2, noise_std=0.1, quantum=0.01)
    a = received(LinkImpairments([spec], H, seed=11))
    b = received(LinkImpairments([spec], H, seed=11))
    c = received(LinkImpairments([spec], H, seed=12))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_adding_a_link_leaves_the_others_draws_unchanged():
    spec = LinkSpec("controller.x", jitter=0.2, dropout=0.3, noise_std=0.5)
    alone = received(LinkImpairments([spec], H, seed=3))
    other = LinkSpec("controller.y", dropout=0.5, noise_std=2.0)
    both = LinkImpairments([other, spec], H, seed=3)
    got = []
    for k in range(400):
        both.transform(k * H, k, Y, 0.0)
        got.append(both.transform(k * H, k, X, float(k)))
    assert np.array_equal(np.array(got), alone)


def test_zeroing_one_impairment_keeps_the_draws_of_the_others():
    noisy = LinkSpec("controller.x", dropout=0.3, noise_std=0.01)
    quiet = LinkSpec("controller.x", dropout=0.3)
    a = received(LinkImpairments([noisy], H, seed=9))
    b = received(LinkImpairments([quiet], H, seed=9))
    assert np.array_equal(np.round(a), b)  # the same samples are dropped (noise << 0.5)
    assert np.mean(np.abs(a - b) > 0) > 0.9


def test_dropout_holds_the_last_value():
    got = received(LinkImpairments([LinkSpec("controller.x", dropout=0.4)], H, seed=2))
    sent = np.arange(400.0)
    lag = sent - got
    assert np.all(lag >= 0) and np.all(np.diff(got) >= 0)  # only past samples, never older than held
    assert 0.3 < np.mean(lag > 0) < 0.5  # about 40 % of the steps hold an older value
    assert np.all(np.isin(got, sent))


def test_jitter_is_a_whole_step_extra_delay_within_its_bound():
    got = received(LinkImpairments([LinkSpec("controller.x", delay=0.1, jitter=0.3)], H, seed=4))
    lag = (np.arange(400.0) - got)[10:]
    assert set(np.unique(lag)) == {1.0, 2.0, 3.0, 4.0}
    assert np.all(np.diff(got) >= 0)  # samples overtaken by newer ones are discarded


def test_noise_and_quantisation():
    spec = LinkSpec("controller.x", noise_std=0.2, quantum=0.05)
    got = received(LinkImpairments([spec], H, seed=8), n=20000, sent=np.full(20000, 3.0))
    assert np.allclose(got / 0.05, np.round(got / 0.05), atol=1e-9)
    assert abs(np.std(got) - 0.2) < 0.01
    assert abs(np.mean(got) - 3.0) < 0.01


def test_a_repeated_call_in_one_step_reuses_its_draws():
    links = LinkImpairments([LinkSpec("controller.x", noise_std=1.0)], H, seed=1)
    first = links.transform(0.0, 0, X, 1.0)
    again = links.transform(0.0, 0, X, 1.0)
    assert first == again
    assert links.transform(0.1, 1, X, 1.0) != first


TARGETS = ["controller.x", "controller.y", "controller.psi"]


def test_parse_links_expands_lists():
    specs = parse_links([{"to": ["controller.x", "controller.y"], "delay": 0.2, "noise_std": 0.05},
                         {"to": "controller.psi", "quantum": 0.01}], TARGETS, seed=1)
    assert [s.target for s in specs] == TARGETS
    assert specs[1] == LinkSpec("controller.y", delay=0.2, noise_std=0.05)


@pytest.mark.parametrize(
    "table, message",
    [
        ({"to": "controller.x"}, "list of tables"),
        ([{"to": "controller.xx"}], "nearest: controller.x"),
        ([{"to": "controller.x", "delay": -0.1}], "'delay' must be >= 0"),
        ([{"to": "controller.x", "dropout": 1.5}], "probability"),
        ([{"to": "controller.x", "lag": 1}], "unknown key(s) lag"),
        ([{"delay": 0.1}], "missing 'to'"),
        ([{"to": "controller.x"}, {"to": "controller.x"}], "already has a link"),
        ([{"to": "controller.x", "noise_std": "big"}], "finite number"),
    ],
)
def test_bad_links_fail_with_the_problem_named(table, message):
    with pytest.raises(LinkError, match=None) as err:
        parse_links(table, TARGETS, seed=1)
    assert message in str(err.value)


def test_random_links_need_a_seed():
    with pytest.raises(LinkError, match="need a seed"):
        parse_links([{"to": "controller.x", "noise_std": 0.1}], TARGETS, seed=None)
    with pytest.raises(ScenarioError, match="integer >= 0"):
        parse_hil({"seed": -1, "links": [{"to": "controller.x", "noise_std": 0.1}]}, ["controller"], TARGETS)
