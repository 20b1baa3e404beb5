"""Experiment protocols: the example file, validation, counterbalancing."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from server.protocol import ProtocolError, latin_square_row, load_protocol, parse_protocol
from server.trial import trial_drivers
from tests.helpers import ROOT

EXAMPLE = ROOT / "server" / "protocols" / "example.toml"
KNOWN = {"dpmp", "dpmp-coc", "ts", "ad", "still", "human"}


def check(name: str) -> None:
    if name not in KNOWN:
        raise ValueError(f"unknown partner {name!r}")


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_example_protocol_loads_and_plans():
    p = load_protocol(EXAMPLE, check)
    assert p.name == "example" and p.order == "counterbalanced"
    plan = p.plan(0)
    assert len(plan) == 10 and plan[0].block.practice and plan[1].block.practice
    assert plan[0].block.config.trial_length_s == 45.0
    assert [t.seed for t in plan[:2]] == [100, 101]
    assert {t.block.name for t in plan[2:]} == {"with-ts", "with-ad"}
    # the two main blocks swap between participants 0 and 1; practice stays first
    order0 = [b.name for b in p.block_order(0)]
    order1 = [b.name for b in p.block_order(1)]
    assert order0[0] == order1[0] == "practice" and order0[1:] == order1[1:][::-1]


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_latin_square_balances_positions_and_carry_over(n):
    rows = n if n % 2 == 0 else 2 * n
    square = [latin_square_row(n, r) for r in range(rows)]
    for row in square:
        assert sorted(row) == list(range(n))
    for pos in range(n):
        assert Counter(row[pos] for row in square) == Counter({c: rows // n for c in range(n)})
    follows = Counter((row[i], row[i + 1]) for row in square for i in range(n - 1))
    assert len(set(follows.values())) == 1 and len(follows) == n * (n - 1)


B = '[[block]]\nname="a"\npartner="dpmp"\n'  # a block's first lines


@pytest.mark.parametrize("text, words", [
    ('name = "x"\n', ["block", "at least one"]),
    ('name = "bad name"\n' + B + 'trials=1\n', ["name"]),
    ('name = "x"\ncolour = 1\n' + B + 'trials=1\n', ["colour"]),
    ('name = "x"\n[[block]]\nname="a"\npartner="robot"\ntrials=1\n', ["partner", "robot"]),
    ('name = "x"\n' + B + 'trials=0\n', ["trials"]),
    ('name = "x"\n' + B + 'trials=3\nseeds=[1,2]\n', ["trials", "2 seeds"]),
    ('name = "x"\n' + B + 'trials=1\npreset="moon"\n', ["preset", "moon"]),
    ('name = "x"\n' + B + 'trials=1\nset={gravity=1}\n', ["set", "gravity"]),
    ('name = "x"\n' + B + 'trials=1\nherder=2\n', ["herder"]),
    ('name = "x"\n' + B + 'trials=1\nseat=2\n', ["seat"]),
    ('name = "x"\n' + B + 'trials=1\nherder=1\nseat=1\n', ["seat", "give herder only"]),
    ('name = "x"\norder="random"\n' + B + 'trials=1\n', ["order"]),
    ('name = "x"\n' + B + 'trials=1\n[[block]]\nname="a"\npartner="ts"\ntrials=1\n', ["differ"]),
    ('name = "x\n', ["TOML"]),
])
def test_invalid_protocols_are_refused_naming_file_and_field(tmp_path, text, words):
    path = write(tmp_path, text)
    with pytest.raises(ProtocolError) as err:
        load_protocol(path, check)
    message = str(err.value)
    assert str(path) in message
    for w in words:
        assert w in message, message


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ProtocolError, match="cannot read"):
        load_protocol(tmp_path / "none.toml", check)


def test_human_blocks_need_a_second_person():
    p = parse_protocol({"name": "hh", "block": [
        {"name": "a", "partner": "human", "trials": 2, "seed": 7}]}, "t", check)
    assert p.needs_second_person
    assert [t.seed for t in p.plan(0)] == [7, 8]



def test_the_herder_a_block_gives_its_participant_is_driven_by_them_and_recorded(tmp_path):
    """``herder = 1``: person 0 drives the top herder, the agent the bottom one, and the
    recording's position says which herder the participant drove."""
    (plan,) = load_protocol(write(tmp_path, 'name = "x"\n' + B + 'trials=1\nherder=1\n'),
                            check).plan(0)
    assert plan.block.herder == 1 and plan.describe()["herder"] == 1
    person = object()
    drivers, described = trial_drivers(plan, [(person, "P1")], lambda name: name)
    assert drivers == ["dpmp", person]
    assert described[1] == {"name": "human", "participant": "P1", "person": 0}


def test_a_protocol_written_with_seat_still_loads_and_is_told_the_new_key(tmp_path):
    path = write(tmp_path, 'name = "x"\n' + B + 'trials=1\nseat=1\n')
    with pytest.warns(FutureWarning) as told:
        (block,) = load_protocol(path, check).blocks
    assert block.herder == 1
    (warning,) = told
    message = str(warning.message)
    assert str(path) in message and "block 'a'" in message and "'herder'" in message
    assert "herder = 1" in message
