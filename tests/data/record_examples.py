"""Write the recordings ``v19-*.jsonl.gz`` beside this file: live trials as the server records
them (``server.trial.LiveTrial``: frames, commands, tick times, input events, the platform in
the header), a scripted person with each agent and two scripted people together, on a virtual
clock. Made once, on one machine, then kept: ``tests/herding/test_recordings.py`` checks on every
machine that each still verifies (``herding replay --check``), and by a closed-loop re-run
where the platform is the one that recorded them.

    .venv/bin/python tests/data/record_examples.py        # refuses to overwrite
"""

from __future__ import annotations

import sys
from pathlib import Path

from herding.config import preset
from herding.inputs import GamepadEvent, KeyEvent, PointerEvent, ReleaseEvent
from herding.rollout import TrialRunner
from policies import registry
from policies.human import HumanController
from server.protocol import Block, TrialPlan
from server.trial import LiveTrial, trial_drivers

HERE = Path(__file__).parent
FRAMES = 250
"""Ticks per recording (5 s): several decisions of every agent."""
PARTNERS = ("ts", "ad", "e2e", "ad-sampled", "human-fit", "human")


def _script(person: int) -> dict[int, list]:
    """Input events by tick for person 0 (bottom) or 1 (top): keys, the pointer, the stick,
    then everything let go; page times in ms as a browser would stamp them."""
    up, down = ("up", "down") if person == 0 else ("down", "up")
    y = -0.2 if person == 0 else 0.2
    script = {
        3: [KeyEvent(up, True)], 20: [KeyEvent("left", True)],
        45: [KeyEvent(up, False)], 60: [KeyEvent("left", False)],
        70: [PointerEvent(0.3, y)], 95: [PointerEvent(-0.1, 0.5 * y)], 120: [PointerEvent(None,
                                                                                         None)],
        130: [GamepadEvent(0.7, -0.4)], 160: [GamepadEvent(-0.2, 0.9)], 190: [ReleaseEvent()],
        200: [KeyEvent(down, True)], 230: [KeyEvent(down, False)],
    }
    return {k: [_stamped(e, k) for e in events] for k, events in script.items()}


def _stamped(event, k: int):
    """The event as it arrives: its page time (ms) and arrival (s) a few ms into tick k."""
    from dataclasses import replace

    return replace(event, t_page=1000.0 + 20.0 * k + 3.0, arrival_s=0.02 * k + 0.004)


def record(partner: str, out: Path) -> Path:
    """One scripted trial with ``partner`` written to ``out``; returns the file."""
    config = preset("paper")
    block = Block(name="examples", partner=partner, config=config, seeds=(1900,))
    plan = TrialPlan(index=0, total=1, block=block, block_position=0, trial_in_block=0,
                     seed=1900)
    people = [(HumanController(), "p-scripted-0"), (HumanController(), "p-scripted-1")]
    drivers, described = trial_drivers(plan, people, lambda name: registry.make(name))
    runner = TrialRunner(config, drivers, seeds=[plan.seed])
    from policies.netmath import describe_platform

    meta = {"source": "tests/data/record_examples.py", "partner": partner,
            "platform": describe_platform()}
    trial = LiveTrial(plan, runner, described, out, meta)
    trial.start()
    scripts = [_script(0), _script(1)]
    for k in range(FRAMES):
        for person, (human, _) in enumerate(people):
            for event in scripts[person].get(k, []):
                human.push(event)
        t = 0.02 * (k + 1)
        trial.tick(k, t, t + 0.0005, 0.0)
    _, error = trial.finish("the example recording ends after 5 s", {})
    if error:
        raise SystemExit(error)
    return out


def main() -> int:
    """Write every example that is not there yet."""
    for partner in PARTNERS:
        out = HERE / f"v19-human-{partner}.jsonl.gz"
        if out.exists():
            print(f"{out.name}: kept (never regenerated)")
            continue
        record(partner, out)
        print(f"wrote {out.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
