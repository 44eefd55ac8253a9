"""Checks of docker-compose.yml that need no docker-compose binary (used by tests/test_deploy.py).

Against the Compose specification's JSON schema (vendored in tests/fixtures/compose/, the one
docker-compose 1.29 validates with), then for what a schema cannot see: interpolations without
defaults, references to services, volumes and networks that are not declared, build contexts
without a Dockerfile, commands naming modules or subcommands that do not exist, settings the app
does not have, and a deployment that would start open (no required API keys, a Redis without a
password or memory cap).
"""

from __future__ import annotations

import ast
import contextlib
import graphlib
import io
import json
import re
import shlex
import tomllib
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import click
import jsonschema
import yaml
from pydantic import ValidationError

from cli.main import build_parser
from core.config import Settings

ROOT = Path(__file__).resolve().parents[1]
COMPOSE_FILE = ROOT / "docker-compose.yml"
COMPOSE_SCHEMA = ROOT / "tests" / "fixtures" / "compose" / "compose_spec.json"

# --- interpolation (docker-compose's grammar: $$, $NAME, ${NAME}, ${NAME:-d}, ${NAME-d}, ${NAME:?e}) ---

_INTERPOLATION = re.compile(
    r"\$(?:(?P<escaped>\$)"
    r"|(?P<named>[_a-zA-Z][_a-zA-Z0-9]*)"
    r"|\{(?P<braced>[_a-zA-Z][_a-zA-Z0-9]*)(?P<op>:?[-?])?(?P<arg>[^}]*)\}"
    r"|(?P<invalid>))"
)


def interpolate_string(value: str, where: str, problems: list[str]) -> str:
    """The value as `docker-compose up` sees it on a machine with no INTERPLAY_* set and no .env."""

    def substitute(match: re.Match[str]) -> str:
        if match["escaped"]:
            return "$"
        name = match["named"] or match["braced"]
        op, arg = match["op"], match["arg"] or ""
        if name is None or (op is None and arg):
            problems.append(f"{where}: invalid interpolation {match.group(0)!r} in {value!r}")
            return ""
        if op in (":-", "-"):
            return arg
        if op in (":?", "?"):
            return f"<required {name}>"  # the file says the operator must set it: intended
        # Unset, docker-compose substitutes "" with a warning: a fresh `docker-compose up` breaks.
        problems.append(f"{where}: ${{{name}}} has no default (write ${{{name}:-...}})")
        return ""

    return _INTERPOLATION.sub(substitute, value)


def _interpolate(node: Any, where: str, problems: list[str]) -> Any:
    if isinstance(node, str):
        return interpolate_string(node, where, problems)
    if isinstance(node, dict):
        return {key: _interpolate(value, f"{where}.{key}", problems) for key, value in node.items()}
    if isinstance(node, list):
        return [_interpolate(value, f"{where}[{i}]", problems) for i, value in enumerate(node)]
    return node


# --- the schema, with the formats docker-compose registers (jsonschema knows none of them) ---

_PORT_RANGE = r"\d+(?:-\d+)?"
_PORTS = re.compile(
    rf"^(?:(?:(?:\[[0-9a-fA-F:.]+\]|[^:\[\]]+):)?(?:{_PORT_RANGE})?:)?{_PORT_RANGE}(?:/\w+)?$"
)
_EXPOSE = re.compile(r"^\d+(?:-\d+)?(?:/[a-zA-Z]+)?$")
# Go's time.ParseDuration, which the Docker engine applies to healthcheck and grace periods.
_DURATION = re.compile(r"^(?:\d+(?:\.\d+)?(?:ns|us|µs|ms|s|m|h))+$")


def _format_checker() -> jsonschema.FormatChecker:
    checker = jsonschema.FormatChecker([])

    @checker.checks("ports")
    def ports(value: object) -> bool:
        return not isinstance(value, str) or bool(_PORTS.match(value))

    @checker.checks("expose")
    def expose(value: object) -> bool:
        return not isinstance(value, str) or bool(_EXPOSE.match(value))

    @checker.checks("duration")
    def duration(value: object) -> bool:
        return not isinstance(value, str) or bool(_DURATION.match(value))

    return checker


def _schema_problems(config: dict[str, Any]) -> list[str]:
    schema = json.loads(COMPOSE_SCHEMA.read_text())
    # Draft 4, as docker-compose 1.29 validates (the file's $schema line names 2019-09, loosely).
    validator = jsonschema.Draft4Validator(schema, format_checker=_format_checker())
    problems = [
        f"schema: {'.'.join(map(str, error.absolute_path)) or '<top>'}: {error.message}"
        for error in sorted(validator.iter_errors(config), key=lambda e: list(map(str, e.absolute_path)))
    ]
    # docker-compose's second pass: each service has an image or a build with a context.
    constraints = jsonschema.Draft4Validator(schema["definitions"]["constraints"]["service"])
    for name, service in _services(config).items():
        normalised = dict(service)
        if isinstance(service.get("build"), str):
            normalised["build"] = {"context": service["build"]}
        problems += [f"services.{name}: {error.message}" for error in constraints.iter_errors(normalised)]
    return problems


# --- what a schema cannot see ---


def _services(config: dict[str, Any]) -> dict[str, dict[str, Any]]:
    services = config.get("services")
    if not isinstance(services, dict):
        return {}
    return {name: service for name, service in services.items() if isinstance(service, dict)}


def _depends_on(service: dict[str, Any]) -> dict[str, str]:
    """Dependency -> condition, from either the list or the mapping form."""
    depends = service.get("depends_on") or {}
    if isinstance(depends, list):
        return {str(name): "service_started" for name in depends}
    return {
        str(name): str((spec or {}).get("condition", "service_started")) if isinstance(spec, dict) else ""
        for name, spec in depends.items()
    }


def _reference_problems(config: dict[str, Any]) -> list[str]:
    services = _services(config)
    volumes = set(config.get("volumes") or {})
    networks = set(config.get("networks") or {}) | {"default"}
    problems: list[str] = []
    order: graphlib.TopologicalSorter[str] = graphlib.TopologicalSorter()
    for name, service in services.items():
        for dependency, condition in _depends_on(service).items():
            order.add(name, dependency)
            target = services.get(dependency)
            if target is None:
                problems.append(f"services.{name}.depends_on: no service {dependency!r}")
                continue
            check = target.get("healthcheck") or {}
            if condition == "service_healthy" and (not check.get("test") or check.get("disable")):
                problems.append(f"services.{name} waits for {dependency!r} healthy; it has no healthcheck")
        for volume in service.get("volumes") or []:
            if isinstance(volume, str):
                source = volume.split(":")[0] if ":" in volume else None
                named = source is not None and not source.startswith((".", "/", "~"))
            else:
                source, named = volume.get("source"), volume.get("type", "volume") == "volume"
            if named and source and source not in volumes:
                problems.append(f"services.{name}.volumes: volume {source!r} is not declared under volumes:")
        used = service.get("networks") or []
        for network in used if isinstance(used, list) else list(used):
            if network not in networks:
                problems.append(f"services.{name}.networks: network {network!r} is not declared")
    try:
        order.prepare()
    except graphlib.CycleError as error:
        problems.append(f"depends_on cycle: {' -> '.join(error.args[1])}")
    return problems


_IMAGE = re.compile(
    r"^(?:[a-zA-Z0-9.-]+(?::\d+)?/)?[a-z0-9]+(?:[._-][a-z0-9]+)*(?:/[a-z0-9]+(?:[._-][a-z0-9]+)*)*"
    r"(?P<tag>:[\w][\w.-]{0,127})?(?P<digest>@sha256:[0-9a-f]{64})?$"
)


def _build_context(service: dict[str, Any]) -> tuple[Path, str] | None:
    build = service.get("build")
    if build is None:
        return None
    if isinstance(build, str):
        return (COMPOSE_FILE.parent / build).resolve(), "Dockerfile"
    context = (COMPOSE_FILE.parent / str(build.get("context", "."))).resolve()
    return context, str(build.get("dockerfile", "Dockerfile"))


def _image_problems(config: dict[str, Any]) -> list[str]:
    problems: list[str] = []
    for name, service in _services(config).items():
        image = service.get("image")
        if isinstance(image, str):
            match = _IMAGE.match(image)
            if match is None:
                problems.append(f"services.{name}.image: {image!r} is not an image reference")
            elif not service.get("build") and not (match["tag"] or match["digest"]):
                # An untagged pull is whatever `latest` is that day.
                problems.append(f"services.{name}.image: {image!r} names no tag")
        context = _build_context(service)
        if context is not None:
            directory, dockerfile = context
            if not directory.is_dir():
                problems.append(f"services.{name}.build: context {directory} does not exist")
            elif not (directory / dockerfile).is_file():
                problems.append(f"services.{name}.build: no {dockerfile} in {directory}")
    return problems


def _binds_at_top_level(module: str, attribute: str) -> str | None:
    """Why `module:attribute` would not import from the repo, or None when it would."""
    path = ROOT.joinpath(*module.split("."))
    source = path.with_suffix(".py") if path.with_suffix(".py").is_file() else path / "__init__.py"
    if not source.is_file():
        return f"no module {module!r} in the repo"
    for node in ast.parse(source.read_text()).body:
        targets: list[ast.expr] = []
        if isinstance(node, ast.Assign):
            targets = node.targets
        elif isinstance(node, ast.AnnAssign | ast.AugAssign):
            targets = [node.target]
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            targets = [ast.Name(id=node.name)]
        if any(isinstance(target, ast.Name) and target.id == attribute for target in targets):
            return None
    return f"{module} binds no {attribute!r} at module level"


def _pyproject() -> dict[str, Any]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _image_distributions() -> set[str]:
    """Names of what the Dockerfile installs: the requirement files of its `pip install -r FILE`
    (the lock), and the dependencies of the project's extras in any `pip install '.[a,b]'`."""
    dockerfile = (ROOT / "Dockerfile").read_text()
    found: set[str] = set()
    for lock in re.findall(r"pip install [^\n]*?-r (\S+)", dockerfile):
        for line in (ROOT / lock).read_text().splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                found.add(re.split(r"[\s\[=<>!~;]", line, maxsplit=1)[0].lower())
    optional = _pyproject()["project"]["optional-dependencies"]
    for group in re.findall(r"pip install [^\n]*'\.\[([\w,-]+)\]'", dockerfile):
        for extra in group.split(","):
            found |= {re.split(r"[\s\[=<>!~;]", dep, maxsplit=1)[0].lower() for dep in optional[extra]}
    return found


def _image_command(context: Path) -> list[str]:
    """The Dockerfile's CMD (exec form), for a built service that gives no command."""
    commands = re.findall(r"^CMD\s+(\[.*\])\s*$", (context / "Dockerfile").read_text(), flags=re.M)
    return list(json.loads(commands[-1])) if commands else []


def _argv_problems(where: str, argv: list[str]) -> tuple[list[str], int | None]:
    """Whether the repo's image can run argv; also the port a server command listens on."""
    if not argv:
        return [f"{where}: empty command"], None
    program, args = argv[0], argv[1:]
    project = _pyproject()["project"]
    if program == "interplay":
        if project.get("scripts", {}).get("interplay") != "cli.main:main":
            return [f"{where}: pyproject.toml no longer maps `interplay` to cli.main:main"], None
        stderr = io.StringIO()
        try:
            with contextlib.redirect_stderr(stderr):
                build_parser().parse_args(args)
        except SystemExit:
            return [f"{where}: `interplay {shlex.join(args)}`: {stderr.getvalue().strip()}"], None
        return [], None
    if program == "uvicorn":
        from uvicorn.main import main as uvicorn_cli  # the click command the `uvicorn` script runs

        problems = []
        if "uvicorn" not in _image_distributions():
            problems.append(f"{where}: the image installs no uvicorn (requirements.lock)")
        try:
            params = uvicorn_cli.make_context("uvicorn", list(args)).params
        except click.ClickException as error:
            return [*problems, f"{where}: `uvicorn {shlex.join(args)}`: {error.format_message()}"], None
        module, _, attribute = str(params["app"]).partition(":")
        why = _binds_at_top_level(module, attribute or "app")
        return [*problems, *([f"{where}: {why}"] if why else [])], int(params["port"])
    if program == "python" and args[:1] == ["-c"] and len(args) >= 2:
        try:
            compile(args[1], f"<{where}>", "exec")
        except SyntaxError as error:
            return [f"{where}: python -c does not compile: {error}"], None
        return [], None
    return [f"{where}: {program!r} is not a program this repo's image is known to provide"], None


def _container_ports(service: dict[str, Any]) -> set[int]:
    ports: set[int] = set()
    for port in service.get("ports") or []:
        if isinstance(port, dict):
            ports.add(int(port["target"]))
        else:
            container = str(port).rsplit(":", 1)[-1].split("/")[0]
            if container.isdigit():  # a range or a malformed port: the schema reports those
                ports.add(int(container))
    return ports


def _command_problems(config: dict[str, Any]) -> list[str]:
    problems: list[str] = []
    for name, service in _services(config).items():
        context = _build_context(service)
        if context is None or context[0] != ROOT:
            continue  # a pulled image: its programs are not in this repo to check
        command = service.get("command")
        if command is None:
            argv = _image_command(ROOT)
        else:
            argv = shlex.split(command) if isinstance(command, str) else [str(part) for part in command]
        found, port = _argv_problems(f"services.{name}.command", argv)
        problems += found
        check = service.get("healthcheck") or {}
        test = check.get("test")
        if isinstance(test, list) and test[:1] == ["CMD"]:
            problems += _argv_problems(f"services.{name}.healthcheck", [str(part) for part in test[1:]])[0]
            urls = re.findall(r"https?://[^'\"\s]+", " ".join(map(str, test)))
            for url in urls:
                if port is not None and urlparse(url).port != port:
                    problems.append(f"services.{name}.healthcheck: {url} is not the port {port} it serves on")
        exposed = _container_ports(service)
        if port is not None and exposed:
            problems.append(
                f"services.{name}.ports: publishes the API itself (in the clear); only the TLS proxy may"
            )
    return problems


def _environment(service: dict[str, Any]) -> dict[str, str]:
    environment = service.get("environment") or {}
    if isinstance(environment, list):
        return dict(item.split("=", 1) if "=" in item else (item, "") for item in map(str, environment))
    return {str(key): "" if value is None else str(value) for key, value in environment.items()}


def _environment_problems(config: dict[str, Any]) -> list[str]:
    prefix = str(Settings.model_config.get("env_prefix", ""))
    problems: list[str] = []
    services = _services(config)
    for name, service in services.items():
        settings: dict[str, str] = {}
        for key, value in _environment(service).items():
            if not key.startswith(prefix):
                continue
            field = key.removeprefix(prefix).lower()
            if field not in Settings.model_fields:
                problems.append(f"services.{name}.environment: {key} is no setting of core.config.Settings")
            else:
                settings[field] = value
        try:
            # model_validate skips the settings sources: only the compose file's values are parsed.
            # A password file lies in the container (a secret): its path is checked, not read.
            Settings.model_validate({k: v for k, v in settings.items() if k != "redis_password_file"})
        except ValidationError as error:
            problems.append(f"services.{name}.environment: {error}")
        redis_url = settings.get("redis_url")
        if redis_url and urlparse(redis_url).hostname not in services:
            problems.append(f"services.{name}.environment: {redis_url} names no service of this file")
    return problems


# --- what keeps the deployment closed: required secrets, an authenticated and capped Redis ---

_REQUIRED = re.compile(r"^\$\{(?P<name>[_a-zA-Z][_a-zA-Z0-9]*):\?[^}]*\}$")


def _is_redis(service: dict[str, Any]) -> bool:
    return str(service.get("image", "")).split("/")[-1].startswith(("redis:", "valkey:"))


def _argv(service: dict[str, Any]) -> list[str]:
    command = service.get("command")
    if command is None:
        context = _build_context(service)
        return _image_command(context[0]) if context is not None and context[0] == ROOT else []
    return shlex.split(command) if isinstance(command, str) else [str(part) for part in command]


def _option(argv: list[str], name: str) -> str | None:
    """The value after `name` in argv (`--opt value` or `--opt=value`), or None when absent."""
    for index, part in enumerate(argv):
        if part == name and index + 1 < len(argv):
            return argv[index + 1]
        if part.startswith(f"{name}="):
            return part.split("=", 1)[1]
    return None


def _required_secrets(raw: dict[str, Any]) -> set[str]:
    """The top-level secrets read from a file compose must be given (`file: ${NAME:?...}`)."""
    secrets = raw.get("secrets") or {}
    return {
        name
        for name, secret in secrets.items()
        if isinstance(secret, dict) and _REQUIRED.match(str(secret.get("file", "")))
    }


def _service_secrets(service: dict[str, Any]) -> set[str]:
    return {
        str(entry["source"] if isinstance(entry, dict) else entry) for entry in service.get("secrets") or []
    }


def _server_argv(service: dict[str, Any]) -> tuple[list[str], str]:
    """The Redis server's argv, and the whole script when it starts from `sh -c` (which writes its
    users file first)."""
    argv = _argv(service)
    if argv[:2] == ["sh", "-c"] and len(argv) > 2:
        with contextlib.suppress(ValueError):
            return shlex.split(argv[2]), argv[2]
        return [], argv[2]
    return argv, ""


def _exposure_problems(raw: dict[str, Any]) -> list[str]:
    """On the file as written (before interpolation): the secrets are required (`${NAME:?...}`), so
    compose refuses to start without them, Redis takes no one without its password (an ACL users
    file with the default user off, its password from a secret file), and everything that talks to
    Redis carries that secret."""
    problems: list[str] = []
    services = _services(raw)
    required = _required_secrets(raw)
    passwords: dict[str, set[str]] = {}  # Redis service -> the required secrets it reads
    for name, service in services.items():
        if not _is_redis(service):
            continue
        argv, script = _server_argv(service)
        where = f"services.{name}.command"
        secrets = _service_secrets(service) & required
        if _option(argv, "--aclfile") is None or "user default off" not in script or not secrets:
            problems.append(
                f"{where}: no --aclfile with the default user off and a password from a required "
                "secret (`file: ${VARIABLE:?...}`): Redis would take anyone"
            )
        else:
            passwords[name] = secrets
        if not any(f"/run/secrets/{secret}" in script for secret in secrets):
            problems.append(f"{where}: reads no password from /run/secrets/<secret>")
        if (_option(argv, "--protected-mode") or "yes").lower() != "yes":
            problems.append(f"{where}: --protected-mode is turned off")
        if _option(argv, "--maxmemory") is None:
            problems.append(f"{where}: no --maxmemory: a flood of jobs would fill the host's memory")
        test = " ".join(map(str, (service.get("healthcheck") or {}).get("test") or []))
        if "REDISCLI_AUTH" not in _environment(service) and "REDISCLI_AUTH" not in test:
            problems.append(f"services.{name}.healthcheck does not authenticate (REDISCLI_AUTH)")
    for name, service in services.items():
        environment = _environment(service)
        redis_url = environment.get("INTERPLAY_REDIS_URL")
        if redis_url is not None:
            target = urlparse(re.sub(r"\$\{[^}]*\}", "x", redis_url)).hostname
            password_file = environment.get("INTERPLAY_REDIS_PASSWORD_FILE", "")
            carried = {
                secret
                for secret in passwords.get(target or "", set()) & _service_secrets(service)
                if password_file == f"/run/secrets/{secret}"
            }
            if target in passwords and not carried:
                problems.append(
                    f"services.{name}.environment: INTERPLAY_REDIS_URL carries no password: set "
                    f"INTERPLAY_REDIS_PASSWORD_FILE to /run/secrets/<one of {sorted(passwords[target])}>, "
                    "a secret of the service"
                )
        argv = _argv(service)
        if argv[:1] != ["uvicorn"]:
            continue
        keys = environment.get("INTERPLAY_API_KEYS", "")
        if not _REQUIRED.match(keys):
            problems.append(
                f"services.{name}.environment: INTERPLAY_API_KEYS must be required "
                "(${INTERPLAY_API_KEYS:?...}): without keys the API would serve open"
            )
        host = _option(argv, "--host") or "127.0.0.1"
        if environment.get("INTERPLAY_HOST") != host:
            problems.append(
                f"services.{name}.environment: INTERPLAY_HOST is not {host!r}, the host its command "
                "binds (the API checks at start that a non-loopback host has keys)"
            )
    return problems


def compose_problems(raw: dict[str, Any]) -> list[str]:
    """Everything wrong with a parsed compose file, as docker-compose or the running stack would find it."""
    problems: list[str] = []
    config = _interpolate(raw, "<file>", problems)
    problems += _schema_problems(config)
    problems += _reference_problems(config)
    problems += _image_problems(config)
    problems += _command_problems(config)
    problems += _environment_problems(config)
    problems += _exposure_problems(raw)
    return problems


def load_compose(text: str) -> dict[str, Any]:
    loaded = yaml.safe_load(text)  # safe_load applies the `<<: *interplay-env` merge as compose does
    assert isinstance(loaded, dict)
    return loaded
