"""Every Python block in the README and the docs runs as printed: in a fresh process, with
nothing defined beforehand, in a folder that has what a checkout has (`policies/`) and
nothing else."""

import importlib.util
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _fresh_env(home: Path, **extra: str) -> dict[str, str]:
    """A new user's environment: nothing but PATH, a home of its own, no screen; JAX's
    compiled programs from the machine's dsact cache (:mod:`dsact.compile_cache`: the same
    programs, loaded instead of compiled), which a user's second command has too."""
    from dsact import compile_cache

    return {"PATH": f"{Path(sys.executable).parent}:/usr/bin:/bin", "JAX_PLATFORMS": "cpu",
            "MPLBACKEND": "Agg", "HOME": str(home),
            compile_cache.ENV_VAR: os.environ.get(compile_cache.ENV_VAR,
                                                  str(compile_cache.default_dir())), **extra}


def _blocks():
    for page in PAGES:
        for k, m in enumerate(BLOCK.finditer(page.read_text())):
            yield pytest.param(m.group(1), id=f"{page.relative_to(ROOT)}#{k + 1}")


def test_the_readme_has_a_python_block():
    assert list(_blocks())


@pytest.mark.slow
@pytest.mark.parametrize("code", list(_blocks()))
def test_a_python_block_runs_as_printed(code, tmp_path):
    (tmp_path / "policies").symlink_to(ROOT / "policies")
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600, env=_fresh_env(tmp_path))
    assert p.returncode == 0, p.stderr[-3000:]


# --- the README's commands ----------------------------------------------------------------------

BASH = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)

#: Flags appended to a README command so that it ends in seconds; every printed flag is kept
#: (argparse takes the last of a repeated flag, and these only cut the budget), so the
#: command still parses, validates and runs end to end as printed.
BUDGET = {
    ("train", "--env"): ["--iterations", "30", "--eval-every", "15", "--eval-episodes", "1",
                         "--checkpoint-every", "15", "--warmup", "300", "--no-progress"],
    ("train", "--resume"): ["--iterations", "45"],
    ("eval",): ["--episodes", "1", "--video-steps", "20"],
    ("suite", "run"): ["--dry-run"],
    ("deploy", "run"): ["--seconds", "2"],
    ("deploy", "bench"): ["--calls", "1000"],
    ("robot", "eval"): ["--scenarios", "2"],
}


def readme_commands() -> list[list[str]]:
    """The ``dsact`` commands of the README's bash blocks, in order, comments removed."""
    out = []
    for block in BASH.findall((ROOT / "README.md").read_text()):
        for line in block.splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["dsact"]:
                out.append(words[1:])
    return out


def _budget(args: list[str]) -> list[str]:
    for key, extra in BUDGET.items():
        if tuple(args[:len(key)]) == key:
            return extra
    return []


def test_the_readme_shows_commands_of_every_kind():
    kinds = {args[0] for args in readme_commands()}
    assert {"train", "eval", "export", "deploy", "robot", "suite"} <= kinds


@pytest.mark.slow
def test_the_readme_commands_run_as_printed(tmp_path):
    """Each command in turn, from a folder like a checkout (``policies/`` only); a run
    directory printed as ``..._<time>`` is the one the train command before it made."""
    (tmp_path / "policies").symlink_to(ROOT / "policies")
    env = _fresh_env(tmp_path, MUJOCO_GL="egl")
    made: dict[str, str] = {}  # printed run name -> the directory a train command made
    for args in readme_commands():
        args = [made.get(a, a) for a in args]
        for a in args:
            assert "<time>" not in a, f"no earlier command made {a}"
        before = set((tmp_path / "runs").glob("*")) if (tmp_path / "runs").exists() else set()
        p = subprocess.run(["dsact", *args, *_budget(args)], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, f"dsact {' '.join(args)}:\n{p.stderr[-3000:]}"
        if args[0] == "train" and "--resume" not in args:
            (new,) = set((tmp_path / "runs").glob("*")) - before
            env_id, algo = args[args.index("--env") + 1], _flag(args, "--algo", "dsac-t")
            seed = _flag(args, "--seed", "0")
            made[f"runs/{env_id}_{algo}_s{seed}_<time>"] = str(new.relative_to(tmp_path))
    assert (tmp_path / "drive.gif").stat().st_size > 0  # eval --render-video wrote it
    assert (tmp_path / "robot.npz").is_file()


def _flag(args: list[str], name: str, default: str) -> str:
    return args[args.index(name) + 1] if name in args else default


def test_the_docs_show_sphinx_roles_as_code():
    spec = importlib.util.spec_from_file_location("docs_roles", ROOT / "tools" / "docs_roles.py")
    roles = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(roles)
    html = ("see :class:<code>dsact.config.RunConfig</code> and :meth:<code>~dsact.api.DSACT.learn</code>;"
            " :param x: stays")
    assert roles.on_page_content(html) == ("see <code>dsact.config.RunConfig</code> and"
                                           " <code>learn</code>; :param x: stays")


# --- the docs pages' commands -------------------------------------------------------------------

#: A word that stands for the reader's own value (ENV_ID, DIR, N) or a synopsis's alternatives
#: and optional parts: a line holding one shows a command's form and is not run.
PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*$|[\[\]|]|\.\.\.")
SHELL_FENCES = ("", "bash", "sh", "console", "shell")


def docs_commands() -> list[tuple[str, list[str]]]:
    """(page, words after ``dsact``) of every ``dsact`` line in the docs pages' shell blocks,
    continuation lines joined and comments removed, in page order."""
    out = []
    for page in sorted((ROOT / "docs").rglob("*.md")):
        fence, block = None, []
        for line in page.read_text().splitlines():
            if line.startswith("```"):
                if fence is None:
                    fence, block = line[3:].strip(), []
                    continue
                if fence in SHELL_FENCES:
                    for cmd in "\n".join(block).replace("\\\n", " ").splitlines():
                        cmd = cmd.strip().removeprefix("$ ")
                        if cmd.startswith("dsact "):
                            out.append((str(page.relative_to(ROOT)),
                                        shlex.split(cmd, comments=True)[1:]))
                fence = None
            elif fence is not None:
                block.append(line)
    return out


def _is_synopsis(args: list[str]) -> bool:
    return any(PLACEHOLDER.search(a) for a in args)


def _docs_params(keep):
    return [pytest.param(args, id=f"{page}:{' '.join(args)[:60]}")
            for page, args in docs_commands() if keep(args)]


def test_the_docs_pages_show_commands_of_every_kind():
    kinds = {args[0] for _, args in docs_commands() if not _is_synopsis(args)}
    assert {"train", "suite", "robot", "export", "deploy"} <= kinds, kinds


@pytest.mark.parametrize("args", _docs_params(lambda a: not _is_synopsis(a)))
def test_a_docs_command_parses_and_a_train_command_builds_a_valid_config(args):
    """Every printed command parses; a printed ``train`` also passes every check of the run
    configuration (sampler and env counts among them), so a combination that cannot start
    fails here, long runs (CarRacing, Humanoid, a Ray cluster) included, without running."""
    from dsact.cli import build_parser
    from dsact.cli.train import settings
    from dsact.config import build_config

    parsed = build_parser().parse_args(args)
    if args[0] == "train" and parsed.resume is None:
        s = settings(parsed)
        build_config(**s)


def _reads_a_later_run(page: str, args: list[str]) -> bool:
    """Whether a ``train`` of ``page`` makes a run directory that a later command reads."""
    if "--run-name" not in args:
        return False
    run = f"{_flag(args, '--out', 'runs')}/{_flag(args, '--run-name', '')}"
    return any(run in later for p, other in docs_commands() if p == page for later in other)


@pytest.mark.slow
def test_the_docs_commands_run_as_printed(tmp_path):
    """Each page's commands in turn, with budget flags appended, from a folder like a checkout.
    A ``train`` runs when a later command of its page reads its run (the others are checked by
    the config test above; the README test runs training end to end); ``suite run`` is a dry
    run, so ``suite report`` of its folder is parsed only."""
    env = _fresh_env(tmp_path, MUJOCO_GL="egl")
    ran = 0
    for page, args in docs_commands():
        if _is_synopsis(args) or args[:2] == ["suite", "report"]:
            continue
        if args[0] == "train" and not _reads_a_later_run(page, args):
            continue
        cwd = tmp_path / page.replace("/", "_")
        if not cwd.exists():
            cwd.mkdir()
            (cwd / "policies").symlink_to(ROOT / "policies")
        p = subprocess.run(["dsact", *args, *_budget(args)], cwd=cwd, env=env,
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, f"{page}: dsact {' '.join(args)}:\n{p.stderr[-3000:]}"
        ran += 1
    assert ran >= 10, ran


def test_the_robot_pages_are_each_at_most_300_lines():
    """The robot's documentation is split by topic (the application and its current results,
    the two reward-study pages, deployment), each page short enough to read through."""
    pages = sorted((ROOT / "docs").glob("robot*.md"))
    assert len(pages) >= 4
    long = {p.name: n for p in pages if (n := len(p.read_text().splitlines())) > 300}
    assert not long, long
    nav = (ROOT / "mkdocs.yml").read_text()
    assert all(p.name in nav for p in pages)
