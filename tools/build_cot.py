"""Write the four-step CoT for a dataset: teacher, validator, kept rows out.

    python tools/build_cot.py --in data/train --out data/train_cot \
        --teacher template|URL --validator rules|URL [--workers N] [--style full]

A URL is an OpenAI-compatible endpoint (``http://host:8000/v1`` from
``vllm serve Qwen/Qwen2.5-VL-72B-Instruct``, or a hosted API whose key is read
from the variable named by --api-key-env). Rerunning continues where a run
stopped. Exit status: 0 done, 1 some rows failed (rerun to retry them),
2 bad input.
"""

from __future__ import annotations

import argparse
import sys

from r2dist.data.cot.build import RulesValidator, TemplateTeacher, build_cot
from r2dist.data.cot.http_client import ChatClient
from r2dist.data.cot.judge_http import HttpJudge
from r2dist.data.cot.teacher_http import HTTP_STYLES, HttpTeacher
from r2dist.data.cot.template import TEMPLATE_STYLES
from r2dist.data.cot.validate import expected_sections
from r2dist.data.io import DatasetError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--in", dest="in_dir", required=True, help="input dataset directory")
    p.add_argument("--out", required=True, help="output dataset directory (appended to)")
    p.add_argument("--teacher", default="template", help="'template' or an endpoint URL")
    p.add_argument("--validator", default="rules", help="'rules' or an endpoint URL (LLM judge)")
    p.add_argument("--workers", type=int, default=1, help="concurrent requests")
    p.add_argument(
        "--style",
        default="full",
        choices=TEMPLATE_STYLES,
        help="chain style, one dataset per SFT ablation (a URL teacher writes "
        f"{', '.join(HTTP_STYLES)}); train such a dataset with data.cot_style=full, "
        "which keeps each sample's own chain",
    )
    p.add_argument("--decimals", type=int, default=2)
    p.add_argument("--model", default="Qwen/Qwen2.5-VL-72B-Instruct", help="teacher model")
    p.add_argument("--judge-model", default=None, help="judge model (default: --model)")
    p.add_argument("--api-key-env", default="OPENAI_API_KEY", help="variable holding the key")
    p.add_argument("--timeout", type=float, default=300.0, help="seconds per request")
    p.add_argument("--retries", type=int, default=3, help="retries after the first attempt")
    p.add_argument("--backoff", type=float, default=1.0, help="first retry delay, seconds")
    p.add_argument("--judge-threshold", type=float, default=7.0, help="keep at score >= this")
    p.add_argument("--temperature", type=float, default=0.7, help="teacher sampling")
    p.add_argument("--max-tokens", type=int, default=4096, help="teacher reply limit")
    p.add_argument("--seed", type=int, default=0, help="backoff jitter")
    p.add_argument("--limit", type=int, default=None, help="only the first N input samples")
    p.add_argument("--no-progress", action="store_true")
    return p


def _client(args: argparse.Namespace, url: str, model: str) -> ChatClient:
    return ChatClient.from_env(
        url,
        model,
        args.api_key_env,
        timeout=args.timeout,
        retries=args.retries,
        backoff=args.backoff,
        seed=args.seed,
    )


def _check(args: argparse.Namespace) -> None:
    if args.workers < 1 or args.retries < 0 or args.timeout <= 0 or args.decimals < 0:
        raise ValueError("--workers >= 1, --retries >= 0, --timeout > 0, --decimals >= 0")
    if args.limit is not None and args.limit < 1:
        raise ValueError("--limit must be >= 1")
    if args.teacher != "template" and args.style not in HTTP_STYLES:
        raise ValueError(
            f"--style {args.style} is template-only; a URL teacher writes {HTTP_STYLES}"
        )


def _components(args: argparse.Namespace):
    """(teacher, validator) from the flags; ValueError names a bad flag."""
    _check(args)
    if args.teacher == "template":
        teacher = TemplateTeacher(args.style, args.decimals)
    else:
        client = _client(args, args.teacher, args.model)
        teacher = HttpTeacher(client, args.decimals, args.style, args.temperature, args.max_tokens)
    if args.validator == "rules":
        validator = RulesValidator(args.decimals, expected_sections(args.style))
    else:
        judge = _client(args, args.validator, args.judge_model or args.model)
        validator = HttpJudge(judge, args.judge_threshold, args.decimals)
    return teacher, validator


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        teacher, validator = _components(args)
    except ValueError as e:
        print(f"build_cot: {e}", file=sys.stderr)
        return 2
    try:
        result = build_cot(
            args.in_dir,
            args.out,
            teacher,
            validator,
            workers=args.workers,
            limit=args.limit,
            decimals=args.decimals,
            progress=not args.no_progress,
        )
    except DatasetError as e:
        print(f"build_cot: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"build_cot: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    print(result.summary())
    return 1 if result.failed else 0


if __name__ == "__main__":
    sys.exit(main())
