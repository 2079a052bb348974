"""The deploy files parse, and everything they name exists in the project.

Checked with the real tools that run here without a Docker engine or a cluster: the
Compose v2 binary (`config`: Compose-spec validation and interpolation), BuildKit's
Dockerfile parser, the Kubernetes OpenAPI schemas (kubernetes-validate, strict: unknown
fields fail), the Envoy binary (`--mode validate`: the full config is built), and the
project's own CLI (`--help` of every command the files run).
"""

from __future__ import annotations

import copy
import re
import subprocess
import sys
import tomllib
import zipfile
from dataclasses import fields
from pathlib import Path
from typing import Any

import kubernetes_validate
import pytest
import yaml
from deployfiles import (
    COMPOSE_FILE,
    DEPLOY,
    DOCKERFILES,
    ENVOY_FILE,
    IMAGE_WORKDIR,
    K8S,
    REPO,
    build_context,
    compose_config,
    dockerfile_stages,
    envoy_binary,
    in_repo,
    k8s_documents,
    k8s_object,
    vgiga_executable,
)

K8S_VERSION = "1.30.0"  # oldest release with every field used (preStop `sleep`)
PORTS = {"http": 8000, "grpc": 50051}


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    return compose_config()


def _settings_env_names() -> set[str]:
    from vgiga_service.settings import Settings

    return {f"VGIGA_{f.name.upper()}" for f in fields(Settings)}


def _help(argv: list[str]) -> str:
    proc = subprocess.run([*argv, "--help"], capture_output=True, text=True, timeout=60,
                          cwd=REPO, check=False)
    assert proc.returncode == 0, f"{argv} --help failed:\n{proc.stderr}"
    return proc.stdout


def _flags(argv: list[str]) -> list[str]:
    return [a for a in argv if a.startswith("--")]


def _local(argv: list[str]) -> list[str]:
    """A container command as it runs here: `vgiga` and `python` from this environment,
    the images' /opt/vgiga (which holds deploy/ as the repo does) is the repo."""
    exe = {"vgiga": vgiga_executable(), "python": sys.executable}
    return [exe.get(argv[0], argv[0]), *(in_repo(a) for a in argv[1:])]


def _split_wait(argv: list[str]) -> tuple[list[str], list[str]]:
    cut = argv.index("--")
    return argv[:cut], argv[cut + 1:]


# ----------------------------------------------------------------------------- compose


def test_compose_services_and_build_files(compose: dict[str, Any]) -> None:
    services = compose["services"]
    assert set(services) == {"server", "proxy", "evaluate"}
    for svc, dockerfile in (("server", "deploy/service.Dockerfile"),
                            ("evaluate", "deploy/harness.Dockerfile")):
        build = services[svc]["build"]
        assert Path(build["context"]) == REPO
        assert build["dockerfile"] == dockerfile and (REPO / dockerfile).is_file()
    for svc in services.values():
        for vol in svc.get("volumes", []):
            assert vol["type"] == "bind"
            if vol["target"] != "/models":  # the model repository: see the test below
                assert Path(vol["source"]).exists(), f"compose mounts missing {vol['source']}"


def test_compose_server_command_env_and_ports(compose: dict[str, Any]) -> None:
    server = compose["services"]["server"]
    cmd = server["command"]
    assert cmd[:2] == ["vgiga", "serve"]
    help_text = _help(_local(cmd[:2]))
    for flag in _flags(cmd):
        assert flag in help_text, f"`vgiga serve` has no {flag}"
    args = dict(zip(cmd[2::2], cmd[3::2], strict=True))
    assert int(args["--http-port"]) == PORTS["http"]
    assert int(args["--grpc-port"]) == PORTS["grpc"]
    assert {int(p) for p in server["expose"]} == set(PORTS.values())
    assert "ports" not in server, "published ports would make --scale server=N collide"
    models = [v for v in server["volumes"] if v["target"] == args["--models"]]
    assert models and models[0]["read_only"] and Path(models[0]["source"]) == REPO / "models"
    unknown = set(server["environment"]) - _settings_env_names()
    assert not unknown, f"the server reads no {sorted(unknown)}"
    from vgiga_service.settings import Settings

    settings = Settings.from_env({k: v or "" for k, v in server["environment"].items()})
    assert settings.control_token is None  # empty by default: reload is off until set
    assert settings.torch_threads == 2  # as in k8s: replicas must not each take all cores
    grace = float(server["stop_grace_period"].rstrip("s"))
    assert grace > settings.drain_timeout_s, "SIGKILL would cut the drain short"
    hc = server["healthcheck"]["test"]
    assert hc[:3] == ["CMD", "python", f"{IMAGE_WORKDIR}/deploy/probe.py"]
    assert hc[3] == f"http://127.0.0.1:{PORTS['http']}/healthz"


def test_compose_token_and_eval_knobs_interpolate() -> None:
    cfg = compose_config({"VGIGA_CONTROL_TOKEN": "s3cret", "VGIGA_EVAL_SCENE": "packed",
                          "VGIGA_TORCH_THREADS": "4",
                          "VGIGA_EVAL_ROUNDS": "3", "VGIGA_EVAL_SEED": "4",
                          "VGIGA_UID": "1234", "VGIGA_HTTP_PUBLISH": "127.0.0.1:18000"})
    assert cfg["services"]["server"]["environment"]["VGIGA_CONTROL_TOKEN"] == "s3cret"
    assert cfg["services"]["server"]["environment"]["VGIGA_TORCH_THREADS"] == "4"
    ev = cfg["services"]["evaluate"]
    cmd = ev["command"]
    assert cmd[cmd.index("--scene") + 1] == "packed"
    assert cmd[cmd.index("--rounds") + 1] == "3"
    assert cmd[cmd.index("--seeds") + 1] == "4"
    assert cmd[cmd.index("--out") + 1] == "/reports/packed"
    assert ev["user"].startswith("1234:")
    assert cfg["services"]["server"]["user"] == ev["user"]  # reads your models, as you
    published = {p["target"]: (p.get("host_ip"), p["published"])
                 for p in cfg["services"]["proxy"]["ports"]}
    assert published[PORTS["http"]] == ("127.0.0.1", "18000")


def test_compose_evaluation_command(compose: dict[str, Any]) -> None:
    ev = compose["services"]["evaluate"]
    wait, cmd = _split_wait(ev["command"])
    assert wait[:2] == ["python", f"{IMAGE_WORKDIR}/deploy/probe.py"]
    assert Path(in_repo(wait[1])) == DEPLOY / "probe.py"
    probe_help = _help(_local(wait[:2]))
    for flag in _flags(wait):
        assert flag in probe_help
    assert wait[-1] == f"http://proxy:{PORTS['http']}/readyz"
    assert "proxy" in compose["services"]
    assert cmd[:2] == ["vgiga", "evaluate"]
    help_text = _help(_local(cmd[:2]))
    for flag in _flags(cmd):
        assert flag in help_text, f"`vgiga evaluate` has no {flag}"
    assert "--grpc" in cmd and cmd[cmd.index("--server") + 1] == f"proxy:{PORTS['grpc']}"
    out = cmd[cmd.index("--out") + 1]
    reports = [v for v in ev["volumes"] if out.startswith(v["target"] + "/")]
    assert reports and not reports[0].get("read_only")
    assert Path(reports[0]["source"]) == DEPLOY / "reports"
    assert ev["depends_on"]["proxy"]["condition"] == "service_started"
    assert compose["services"]["proxy"]["depends_on"]["server"]["condition"] == "service_healthy"
    assert ev["restart"] == "no"


# ----------------------------------------------------------------------------- envoy


def _envoy_validate(config: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(envoy_binary()), "--mode", "validate", "-c", str(config),
                           "--disable-hot-restart", "--log-level", "warn"],
                          capture_output=True, text=True, timeout=60, check=False)


def test_envoy_config_validates_with_envoy() -> None:
    done = _envoy_validate(ENVOY_FILE)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "OK" in done.stdout
    assert "deprecated" not in (done.stdout + done.stderr).lower()


def test_envoy_validation_is_strict(tmp_path: Path) -> None:
    cfg = yaml.safe_load(ENVOY_FILE.read_text())
    cfg["static_resources"]["clusters"][0]["lb_polcy"] = "ROUND_ROBIN"
    bad = tmp_path / "envoy.yaml"
    bad.write_text(yaml.safe_dump(cfg))
    done = _envoy_validate(bad)
    assert done.returncode != 0 and "lb_polcy" in done.stdout + done.stderr


def test_envoy_balances_compose_replicas_per_request(compose: dict[str, Any]) -> None:
    cfg = yaml.safe_load(ENVOY_FILE.read_text())
    proxy = compose["services"]["proxy"]
    mount = {v["target"]: Path(v["source"]) for v in proxy["volumes"]}
    config_arg = proxy["command"][proxy["command"].index("-c") + 1]
    assert mount[config_arg] == ENVOY_FILE
    listeners = {ls["name"]: ls["address"]["socket_address"]["port_value"]
                 for ls in cfg["static_resources"]["listeners"]}
    assert listeners == {"rest": PORTS["http"], "grpc": PORTS["grpc"]}
    from vgiga_service.settings import Settings

    for ls in cfg["static_resources"]["listeners"]:  # retries need the whole body kept
        assert ls["per_connection_buffer_limit_bytes"] >= Settings().max_body_bytes
    assert {p["target"] for p in proxy["ports"]} == set(PORTS.values())
    clusters = {c["name"]: c for c in cfg["static_resources"]["clusters"]}
    for kind, cluster in (("http", clusters["vgiga_rest"]), ("grpc", clusters["vgiga_grpc"])):
        dns = cluster["cluster_type"]["typed_config"]
        assert dns["@type"].endswith("envoy.extensions.clusters.dns.v3.DnsCluster")
        assert not dns.get("all_addresses_in_single_endpoint")  # one upstream per replica
        assert cluster["lb_policy"] == "ROUND_ROBIN"
        (ep,) = cluster["load_assignment"]["endpoints"][0]["lb_endpoints"]
        addr = ep["endpoint"]["address"]["socket_address"]
        assert addr["address"] in compose["services"]["server"]["networks"]["default"][
            "aliases"]  # the compose DNS name of the replicas
        headless = k8s_object("Service", addr["address"])  # ... and the pods' in Kubernetes
        assert headless["spec"]["clusterIP"] == "None"
        assert {p["port"] for p in headless["spec"]["ports"]} >= {PORTS[kind]}
        assert addr["port_value"] == PORTS[kind]
    opts = clusters["vgiga_grpc"]["typed_extension_protocol_options"]
    http2 = opts["envoy.extensions.upstreams.http.v3.HttpProtocolOptions"]["explicit_http_config"]
    assert "http2_protocol_options" in http2
    assert clusters["vgiga_rest"]["health_checks"][0]["http_health_check"]["path"] == "/readyz"
    assert "grpc_health_check" in clusters["vgiga_grpc"]["health_checks"][0]


def test_compose_envoy_command_runs_with_envoy(compose: dict[str, Any]) -> None:
    cmd = compose["services"]["proxy"]["command"]
    assert cmd[0] == "envoy"
    argv = [str(envoy_binary()), *cmd[1:]]
    argv[argv.index("-c") + 1] = str(ENVOY_FILE)
    assert "--disable-hot-restart" in argv  # several Envoys on one host (as in the tests)
    done = subprocess.run([*argv, "--mode", "validate"],
                          capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    image = compose["services"]["proxy"]["image"]
    version = subprocess.run([str(envoy_binary()), "--version"], capture_output=True,
                             text=True, check=True).stdout
    assert image.startswith("envoyproxy/envoy:v")
    assert f"/{image.split(':v')[1]}/" in version, "the image and the tested Envoy differ"


# ----------------------------------------------------------------------------- Dockerfiles


@pytest.mark.parametrize("name", DOCKERFILES)
def test_dockerfile_copies_exist_in_the_build_context(name: str, tmp_path: Path) -> None:
    """Rebuild the context as `docker build` would send it (the .dockerignore applied),
    check every COPY source is in it, and build the project's wheel from it."""
    _, stages = dockerfile_stages(name)
    context = set(build_context(name))
    assert "pyproject.toml" in context
    assert not [p for p in context if "__pycache__" in p or p.startswith("tests/")]
    for stage in stages:
        for values, flags in stage.all("COPY"):
            if any(f.startswith("--from=") for f in flags):
                continue
            for src in values[:-1]:
                src = src.rstrip("/")
                assert src in context or any(p.startswith(src + "/") for p in context), \
                    f"{name}: COPY {src} is not in the build context"
    ctx = tmp_path / "ctx"
    for rel in context:
        (ctx / rel).parent.mkdir(parents=True, exist_ok=True)
        (ctx / rel).write_bytes((REPO / rel).read_bytes())
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                           "--no-build-isolation", "-w", str(tmp_path / "dist"), str(ctx)],
                          capture_output=True, text=True, timeout=180, check=False)
    assert done.returncode == 0, done.stderr
    (whl,) = (tmp_path / "dist").glob("vgiga-*.whl")
    tops = {n.split("/")[0] for n in zipfile.ZipFile(whl).namelist()}
    # One distribution: the image must hold every package (the `vgiga` command imports
    # each component's light `commands` module), whatever extra it installs.
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    include = pyproject["tool"]["setuptools"]["packages"]["find"]["include"]
    wanted = {p.rstrip("*").split(".")[0] for p in include}
    assert wanted <= tops, f"{name}: the image's install lacks {sorted(wanted - tops)}"
    names = zipfile.ZipFile(whl).namelist()
    assert "vgiga_proto/vgiga_pb2.py" in names  # generated stubs ship in the image


@pytest.mark.parametrize("name", DOCKERFILES)
def test_dockerfile_runtime_stage(name: str) -> None:
    args, stages = dockerfile_stages(name)
    assert args["PYTHON_IMAGE"].startswith("python:3.11")
    final = stages[-1]
    (user,), _ = final.all("USER")[-1]
    uid = user.split(":")[0]
    assert uid.isdigit() and int(uid) != 0, "the image must run as a numeric non-root user"
    assert final.all("STOPSIGNAL")[-1][0] == ("SIGTERM",)
    (workdir,), _ = final.all("WORKDIR")[-1]
    assert workdir == IMAGE_WORKDIR
    copied = {Path(v[-1]) / Path(src).name if v[-1].endswith("/") else Path(v[-1])
              for v, _ in final.all("COPY") for src in v[:-1]}
    assert Path("/opt/vgiga/deploy/probe.py") in copied
    if name.startswith("service"):
        assert Path("/opt/vgiga/deploy/reload.py") in copied
    cmd = final.all("CMD")[-1][0]
    assert cmd[0] == "vgiga"
    _help(_local([a for a in cmd if a != "--help"]))  # the default command exists


def test_service_image_ports_env_health_and_torch_args(compose: dict[str, Any]) -> None:
    _args, stages = dockerfile_stages("service.Dockerfile")
    build, final = stages
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    pin = next(d for d in pyproject["project"]["optional-dependencies"]["core"]
               if d.startswith("torch=="))
    stage_args = dict(v[0].split("=", 1) for v, _ in build.all("ARG"))
    assert f"torch=={stage_args['TORCH_VERSION']}" == pin
    assert stage_args["TORCH_INDEX_URL"].endswith("/cpu")
    runs = " ".join(v[0] for v, _ in build.all("RUN"))
    assert '--index-url "${TORCH_INDEX_URL}" "torch==${TORCH_VERSION}"' in runs
    assert 'pip install ".[service]"' in runs
    build_args = compose["services"]["server"]["build"]["args"]
    assert build_args == {k: stage_args[k] for k in ("TORCH_VERSION", "TORCH_INDEX_URL")}
    exposed = {int(p) for v, _ in final.all("EXPOSE") for p in v}
    assert exposed == set(PORTS.values())
    env = final.env()
    assert int(env["VGIGA_HTTP_PORT"]) == PORTS["http"]
    assert int(env["VGIGA_GRPC_PORT"]) == PORTS["grpc"]
    assert env["VGIGA_MODELS"] == "/models"
    assert final.all("VOLUME")[-1][0] == ("/models",)
    assert not {k for k in env if k.startswith("VGIGA_")} - _settings_env_names()
    (kind, check), flags = final.all("HEALTHCHECK")[-1]
    assert kind == "CMD"
    assert check == ('python /opt/vgiga/deploy/probe.py '
                     '"http://127.0.0.1:${VGIGA_HTTP_PORT}/healthz"')
    assert any(f.startswith("--start-period=") for f in flags)


def test_harness_image_system_libraries() -> None:
    _, stages = dockerfile_stages("harness.Dockerfile")
    runs = " ".join(v[0] for v, _ in stages[-1].all("RUN"))
    run_script = (REPO / "run").read_text()
    wanted = re.search(r"apt-get install -y -qq ([a-z0-9.\- ]+?) >", run_script).group(1).split()
    for pkg in wanted:  # the same list as ./run installs for Open3D
        assert f" {pkg}" in runs
    assert 'pip install ".[sim]"' in " ".join(v[0] for v, _ in stages[0].all("RUN"))
    assert "torch" not in runs


# ----------------------------------------------------------------------------- Kubernetes


def test_k8s_manifests_validate_against_the_api_schema() -> None:
    listed = {p.name for p, _ in k8s_documents()} | {"kustomization.yaml"}
    assert listed == {p.name for p in K8S.glob("*.yaml")}, "kustomization.yaml misses a file"
    kinds = set()
    for path, doc in k8s_documents():
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
        kinds.add(doc["kind"])
        assert path.suffix == ".yaml"
    assert kinds == {"ConfigMap", "PersistentVolumeClaim", "Deployment", "Service",
                     "HorizontalPodAutoscaler", "PodDisruptionBudget"}


def test_k8s_models_loader_mounts_the_model_volume_writable() -> None:
    path = K8S / "tools" / "models-loader.yaml"
    (pod,) = list(yaml.safe_load_all(path.read_text()))
    kubernetes_validate.validate(pod, K8S_VERSION, strict=True)
    (ctr,) = pod["spec"]["containers"]
    deployment = k8s_object("Deployment", "vgiga-server")["spec"]["template"]["spec"]
    server = deployment["containers"][0]
    assert ctr["image"] == server["image"]
    (mount,) = ctr["volumeMounts"]
    assert not mount.get("readOnly")
    assert mount["mountPath"] == next(m["mountPath"] for m in server["volumeMounts"]
                                      if m["name"] == "models")
    claim = pod["spec"]["volumes"][0]["persistentVolumeClaim"]["claimName"]
    assert claim == k8s_object("PersistentVolumeClaim", claim)["metadata"]["name"]
    assert pod["spec"]["securityContext"]["runAsUser"] == \
        deployment["securityContext"]["runAsUser"]  # what it writes, the servers can read


def test_kustomization_sets_the_service_image() -> None:
    kust = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    (image,) = kust["images"]
    (ctr,) = _pod()["spec"]["containers"]
    compose = compose_config()
    assert image["name"] == ctr["image"].split(":")[0]
    assert f"{image['newName']}:{image['newTag']}" == compose["services"]["server"]["image"]


def test_k8s_proxy_runs_the_compose_envoy_config(compose: dict[str, Any],
                                                  tmp_path: Path) -> None:
    """deploy/envoy as a kustomization: the same envoy.yaml, the same image, its ports."""
    kust = yaml.safe_load((ENVOY_FILE.parent / "kustomization.yaml").read_text())
    (gen,) = kust["configMapGenerator"]
    assert gen["files"] == [ENVOY_FILE.name]
    docs = [d for name in kust["resources"]
            for d in yaml.safe_load_all((ENVOY_FILE.parent / name).read_text()) if d]
    for doc in docs:
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)
    dep = next(d for d in docs if d["kind"] == "Deployment")
    svc = next(d for d in docs if d["kind"] == "Service")
    pod = dep["spec"]["template"]
    (ctr,) = pod["spec"]["containers"]
    assert ctr["image"] == compose["services"]["proxy"]["image"]
    (vol,) = pod["spec"]["volumes"]
    assert vol["configMap"]["name"] == gen["name"]
    (mount,) = ctr["volumeMounts"]
    config_arg = ctr["args"][ctr["args"].index("-c") + 1]
    assert mount["name"] == vol["name"] and config_arg == f"{mount['mountPath']}/envoy.yaml"
    argv = [str(envoy_binary()), *ctr["args"], "--mode", "validate"]
    argv[argv.index("-c") + 1] = str(ENVOY_FILE)
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    cfg = yaml.safe_load(ENVOY_FILE.read_text())
    listeners = {ls["address"]["socket_address"]["port_value"]
                 for ls in cfg["static_resources"]["listeners"]}
    assert {p["containerPort"] for p in ctr["ports"]} == listeners
    names = {p["name"] for p in ctr["ports"]}
    assert all(p["targetPort"] in names for p in svc["spec"]["ports"])
    assert svc["spec"]["selector"].items() <= pod["metadata"]["labels"].items()
    assert not svc["spec"]["selector"].items() <= _pod()["metadata"]["labels"].items()


def test_k8s_validation_is_strict() -> None:
    dep = copy.deepcopy(k8s_object("Deployment", "vgiga-server"))
    dep["spec"]["template"]["spec"]["containers"][0]["readinesProbe"] = {}
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(dep, K8S_VERSION, strict=True)


def _pod() -> dict[str, Any]:
    return k8s_object("Deployment", "vgiga-server")["spec"]["template"]


def test_k8s_deployment_probes_ports_env_and_termination() -> None:
    dep = k8s_object("Deployment", "vgiga-server")
    pod = _pod()
    assert dep["spec"]["selector"]["matchLabels"].items() <= pod["metadata"]["labels"].items()
    (ctr,) = pod["spec"]["containers"]
    help_text = _help(_local(ctr["command"]))
    assert "--models" in help_text
    ports = {p["name"]: p["containerPort"] for p in ctr["ports"]}
    assert ports == PORTS
    assert ctr["livenessProbe"]["httpGet"]["path"] == "/healthz"
    for probe in ("readinessProbe", "startupProbe"):
        assert ctr[probe]["httpGet"]["path"] == "/readyz"
    for probe in ("livenessProbe", "readinessProbe", "startupProbe"):
        assert ctr[probe]["httpGet"]["port"] in ports
    startup = ctr["startupProbe"]
    assert startup["periodSeconds"] * startup["failureThreshold"] >= 120  # checkpoint load
    config = k8s_object("ConfigMap", ctr["envFrom"][0]["configMapRef"]["name"])["data"]
    env_names = set(config) | {e["name"] for e in ctr["env"]}
    assert not env_names - _settings_env_names(), "an env var the server does not read"
    from vgiga_service.settings import Settings

    settings = Settings.from_env(config)
    assert settings.http_port == PORTS["http"] and settings.grpc_port == PORTS["grpc"]
    assert settings.grpc_max_connection_age_s > 0
    token = next(e for e in ctr["env"] if e["name"] == "VGIGA_CONTROL_TOKEN")
    assert token["valueFrom"]["secretKeyRef"]["optional"] is True
    mounts = {m["name"]: m for m in ctr["volumeMounts"]}
    models = mounts["models"]
    assert models["mountPath"] == str(settings.models) and models["readOnly"]
    vols = {v["name"]: v for v in pod["spec"]["volumes"]}
    claim = vols["models"]["persistentVolumeClaim"]["claimName"]
    k8s_object("PersistentVolumeClaim", claim)
    grace = pod["spec"]["terminationGracePeriodSeconds"]
    pre_stop = ctr["lifecycle"]["preStop"]["sleep"]["seconds"]
    assert grace > pre_stop + settings.drain_timeout_s
    _, stages = dockerfile_stages("service.Dockerfile")
    (user,), _ = stages[-1].all("USER")[-1]
    assert str(pod["spec"]["securityContext"]["runAsUser"]) == user.split(":")[0]
    assert dep["spec"]["strategy"]["rollingUpdate"]["maxUnavailable"] == 0
    annotations = pod["metadata"]["annotations"]
    assert int(annotations["prometheus.io/port"]) == PORTS["http"]


def test_k8s_services_hpa_pdb_point_at_the_pods() -> None:
    labels = _pod()["metadata"]["labels"]
    ports = {p["name"] for p in _pod()["spec"]["containers"][0]["ports"]}
    services = [d for _, d in k8s_documents() if d["kind"] == "Service"]
    assert {s["metadata"]["name"] for s in services} == {"vgiga", "vgiga-pods"}
    for svc in services:
        assert svc["spec"]["selector"].items() <= labels.items()
        for port in svc["spec"]["ports"]:
            assert port["targetPort"] in ports and port["port"] == PORTS[port["targetPort"]]
    headless = k8s_object("Service", "vgiga-pods")
    assert headless["spec"]["clusterIP"] == "None"
    hpa = k8s_object("HorizontalPodAutoscaler", "vgiga-server")
    assert hpa["spec"]["scaleTargetRef"] == {"apiVersion": "apps/v1", "kind": "Deployment",
                                             "name": "vgiga-server"}
    assert hpa["spec"]["minReplicas"] >= 2
    pdb = k8s_object("PodDisruptionBudget", "vgiga-server")
    assert pdb["spec"]["selector"]["matchLabels"].items() <= labels.items()
    assert pdb["spec"]["minAvailable"] < hpa["spec"]["minReplicas"]


def test_compose_file_is_plain_yaml() -> None:
    raw = yaml.safe_load(COMPOSE_FILE.read_text())
    assert set(raw) == {"name", "services"}


def test_compose_model_repository_is_servable_by_the_image_user(compose: dict[str, Any]) -> None:
    """`docker compose up` serves the checkout's models/ as user 10001: every version there
    must be complete and readable by others (a private umask would lock the server out)."""
    server = compose["services"]["server"]
    (mount,) = [v for v in server["volumes"] if v["target"] == "/models"]
    root = Path(mount["source"])
    models = [m for m in root.iterdir() if m.is_dir()] if root.is_dir() else []
    versions = [v for m in models if not m.name.startswith(".")
                for v in m.iterdir() if v.is_dir() and v.name.isdigit()]
    if not versions:
        pytest.skip(f"{root} holds no model version yet: `docker compose up` would never be "
                    "ready (ship one, or set VGIGA_MODELS_DIR)")
    for version in versions:
        for name in ("model.safetensors", "config.json"):
            path = version / name
            assert path.is_file(), f"{version} has no {name}"
            assert path.stat().st_mode & 0o004, f"{path} is not readable by the image's user"
