"""The r2dist command line: ``python -m r2dist.launch recipe=NAME_OR_PATH [key=value ...]``.

Resolves the recipe and overrides into one ``Config``, checks every value
(``r2dist.validate``) and every path and function it names (``r2dist.names``),
``--dry-run`` included, and runs the stages, which save it as
``OUTPUT_DIR/config.yaml``. Configuration mistakes, output directories or
checkpoints a run cannot use safely, and a learner rank lost under runtime=ray
(``LearnerGroupError``: rerun with resume=auto) end with one ``error:`` line and
exit status 2, never a traceback.
"""

from __future__ import annotations

import json
import logging
import os
import shlex
import sys
from collections.abc import Sequence

from r2dist.data.io import DatasetError
from r2dist.recipes import RecipeError, available_recipes, config_text, load_config
from r2dist.train.errors import RunError

USAGE = """\
usage: python -m r2dist.launch recipe=NAME_OR_PATH [key=value ...] [--dry-run]

  recipe=NAME_OR_PATH  a recipe name (below; more from $R2DIST_RECIPES) or a YAML file
  key=value            dotted overrides, values in YAML: grpo.steps=10 stages=[sft]
                       reward.weights.tem=0 resume=auto
  --dry-run            resolve and check the config, print it; write nothing, train nothing
  -h, --help           this message

recipes: {recipes}
"""


def _usage() -> str:
    return USAGE.format(recipes=", ".join(available_recipes()) or "none found")


def _split(args: Sequence[str]) -> tuple[str, list[str], bool]:
    """(recipe, overrides, dry_run) from the arguments."""
    recipes = [a.partition("=")[2] for a in args if a.startswith("recipe=")]
    flags = [a for a in args if a.startswith("-")]
    unknown = [f for f in flags if f != "--dry-run"]
    if unknown:
        raise RecipeError(f"unknown option '{unknown[0]}' (see --help)")
    if len(recipes) != 1 or not recipes[0]:
        raise RecipeError("give exactly one recipe=NAME_OR_PATH (see --help)")
    overrides = [a for a in args if not a.startswith(("recipe=", "-"))]
    return recipes[0], overrides, "--dry-run" in flags


def _resume_hint(args: Sequence[str]) -> str:
    kept = [a for a in args if not a.startswith(("resume=", "--dry-run"))]
    return shlex.join(["python", "-m", "r2dist.launch", *kept, "resume=auto"])


def quiet_libraries() -> None:
    """Keep the console for r2dist's own progress bars: no per-file HF bars or DS banners."""
    os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
    os.environ.setdefault("HF_HUB_DISABLE_PROGRESS_BARS", "1")
    import torch

    if not torch.cuda.is_available():
        os.environ.setdefault("DS_ACCELERATOR", "cpu")
    import transformers

    transformers.utils.logging.set_verbosity_error()
    transformers.utils.logging.disable_progress_bar()
    logging.getLogger("DeepSpeed").setLevel(logging.ERROR)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(_usage())
        return 0
    try:
        recipe, overrides, dry_run = _split(args)
        cfg = load_config(recipe, overrides, resolve_names=True)
        if dry_run:
            print(config_text(cfg), end="")
            return 0
        quiet_libraries()
        from r2dist.train import pipeline  # lazy: the CLI's errors need no training stack

        result = pipeline.run(cfg)
    except (RecipeError, DatasetError, RunError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\ninterrupted; to continue this run: {_resume_hint(args)}", file=sys.stderr)
        return 130
    print(json.dumps(result, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
