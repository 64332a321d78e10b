"""The names a behaviour may use for each env's observation dimensions.

python -m trl_unlearn.features                 # every env's
python -m trl_unlearn.features CartPole-v1     # one env's: name = x[index] (or env=cartpole's name)
"""

from __future__ import annotations

import sys

from omegaconf import OmegaConf

from trl_unlearn.behaviours.language import FEATURES
from trl_unlearn.common.errors import command, end_process, print_for_reader
from trl_unlearn.common.validation import CONFIG_DIR

__all__ = ["describe", "main"]


def describe(env_id: str) -> str:
    """``env_id``'s feature names, one ``name = x[i]`` per line (a line saying so when it names none)."""
    names = FEATURES.get(env_id)
    if not names:
        return f"{env_id}: no named features; write x[i], or name them with +env.features={{name: i}}"
    return "\n".join([f"{env_id}:"] + [f"  {name} = x[{index}]" for name, index in names.items()])


@command
def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    presets = CONFIG_DIR / "env"
    # env=cartpole's name as well as its id; a preset's yaml is data, loaded without running code.
    args = [
        OmegaConf.load(presets / f"{arg}.yaml").env.id if (presets / f"{arg}.yaml").is_file() else arg
        for arg in args
    ]
    if any(arg in ("-h", "--help") for arg in args):
        print(__doc__.strip())
        return 0
    unknown = [arg for arg in args if arg not in FEATURES]
    if unknown:
        print(
            f"error: {unknown[0]!r} names no env with features here; one of: {', '.join(FEATURES)}",
            file=sys.stderr,
        )
        return 2
    print_for_reader("\n".join(describe(env_id) for env_id in (args or FEATURES)))
    return 0


if __name__ == "__main__":
    end_process(main())
