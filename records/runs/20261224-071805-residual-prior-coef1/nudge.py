"""The scripted team with every LLR's heading or camera moved by a constant: how sensitive each study row is
to a small change of the proposal (nudge.txt holds the output).

Usage, from the repository root: python nudge.py crowd16,env-I 0.005,-0.005 psi
"""

from __future__ import annotations

import sys

from fireevac.eval.generalist_study import STUDY_ROWS, sim_config_of
from fireevac.eval.metrics import crowd_shares, mean_se
from fireevac.eval.runner import EvalConfig, evaluate_cell
from fireevac.policies.scripted import ScriptedTeam


class Nudged:
    """The scripted team, every LLR's ``which`` action number (theta or psi) plus ``offset`` radians."""

    def __init__(self, sim, offset: float, which: str):
        self.team = ScriptedTeam(sim)
        self.offset = offset
        names = sim.layout.action_names
        self.cols = [j for j, n in enumerate(names) if n.startswith("llr") and n.endswith(which)]

    def reset(self):
        self.team.reset()

    def act(self, obs, first):
        a = self.team.act(obs, first).copy()
        a[:, self.cols] += self.offset
        return a

    def __getattr__(self, k):
        return getattr(self.team, k)


def main() -> None:
    rows, offsets, which = sys.argv[1].split(","), [float(x) for x in sys.argv[2].split(",")], sys.argv[3]
    ec = EvalConfig(episodes=200, seed=0, batch_size=100)
    for name in rows:
        row = next(r for r in STUDY_ROWS if r.name == name)

        def run(policy, label, row=row):
            cell = evaluate_cell(policy, row.env, row.radius, eval_config=ec, base=sim_config_of(row), map=row.world(),
                                 conditions=("rescue",), label=label)  # fmt: skip
            return crowd_shares(cell.results["rescue"], t_max=cell.t_max)["rescued_share"]

        base = run("scripted", "scripted")
        for off in offsets:
            x = run(lambda sim, off=off: Nudged(sim, off, which), f"nudged{off}")
            d = mean_se((x - base).tolist())
            print(f"{name} llr.{which} {off:+.3f}: {100 * x.mean():.1f} vs {100 * base.mean():.1f}, "
                  f"paired {100 * d.mean:+.2f} ± {100 * d.se:.2f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
