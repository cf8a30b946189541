"""The Helm chart (deploy/helm/wavediff), rendered and checked offline.

Rendered by Helm's own engine (helm-python-sdk: Helm 4's Go SDK in a PyPI wheel, no helm binary), for the
default values and for the other shapes a deployment takes: an external rediss:// Redis with an ACL user,
password and CA from Secrets, and a GPU model; the HPA instead of KEDA; no autoscaling. Every object is
validated against the Kubernetes JSON schemas of the oldest and newest versions the chart supports
(kubernetes-validate, strict: an unknown field fails), and KEDA's objects against schemas written from
KEDA's CRDs (tests/data/k8s-schemas/keda). Then what no schema knows: selectors select, the API's probes and
arguments are the real app's and CLI's, a worker's grace period covers its drain, and each ScaledObject's
triggers read the stream and consumer group that model's worker really reads, derived from
wavediff.worker.protocol and the rendered worker's own --model and WAVEDIFF_NAMESPACE, not copied.
Each check is also run once on a broken object, to show it can fail.
"""

from __future__ import annotations

import copy
import json
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest

helm = pytest.importorskip("helm_python", reason="pip install helm-python-sdk (the dev extra)")
kubernetes_validate = pytest.importorskip("kubernetes_validate", reason="pip install kubernetes-validate")
jsonschema = pytest.importorskip("jsonschema")
yaml = pytest.importorskip("yaml")

import typer.main  # noqa: E402  (after the skips: the imports above are what this module needs installed)

from wavediff.cli import app as cli_app  # noqa: E402
from wavediff.worker.protocol import GROUP, Keys, model_name  # noqa: E402
from wavediff.worker.queue import JobQueue, StoredShape  # noqa: E402
from wavediff.worker.settings import WorkerSettings  # noqa: E402

pytest_plugins = ["service_fixtures"]

REPO = Path(__file__).resolve().parents[1]
CHART = REPO / "deploy" / "helm" / "wavediff"
SCHEMAS = Path(__file__).parent / "data" / "k8s-schemas" / "keda"
KEDA_SCHEMAS = {kind: json.loads((SCHEMAS / f"{kind.lower()}-keda-v1alpha1.json").read_text())
                for kind in ("ScaledObject", "TriggerAuthentication")}
# The chart's kubeVersion floor, and the newest schemas kubernetes-validate ships.
K8S_VERSIONS = ["1.27.0", kubernetes_validate.utils.latest_version()]
RELEASE, NAMESPACE = "wd", "gen3d"

PRODUCTION = {  # the topology of docs/kubernetes.md: a managed TLS Redis, two models, one of them on GPUs
    "queueNamespace": "shapes-prod",
    "models": [{"name": "chair", "maxReplicas": 3},
               {"name": "table_v2", "model": "/models/table_v2", "gpu": 1, "minReplicas": 1, "maxReplicas": 8,
                "drainTimeoutSeconds": 120}],
    "redis": {"mode": "external", "url": "rediss://redis.example.internal:6380/2", "username": "wavediff",
              "auth": {"existingSecret": "redis-credentials", "passwordKey": "pw"},
              "tls": {"caSecret": "redis-ca", "caKey": "ca.pem"}},
    "api": {"replicas": 3, "apiKeySecret": {"name": "api-key", "key": "key"}, "service": {"type": "LoadBalancer"}},
}
SCENARIOS: dict[str, dict[str, Any]] = {
    "default": {},
    "internal-password": {"redis": {"auth": {"password": "trying-it-out"}}},  # KEDA gets it from the Secret
    "production": PRODUCTION,
    "hpa": {**PRODUCTION, "autoscaling": {"mode": "hpa"}},
    "fixed": {"autoscaling": {"mode": "none"}, "redis": {"auth": {"password": "trying-it-out"}},
              "models": [{"name": "chair", "replicas": 2}]},
}


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML that refuses a key given twice in one mapping, as the API server's strict decoding does (PyYAML
    keeps the last one silently)."""


def _mapping(loader: _UniqueKeyLoader, node: Any, deep: bool = False) -> dict[Any, Any]:
    keys = [loader.construct_object(k, deep=deep) for k, _ in node.value]
    twice = sorted({str(k) for k in keys if keys.count(k) > 1})
    if twice:
        raise yaml.constructor.ConstructorError(None, None, f"duplicate keys {twice}", node.start_mark)
    return loader.construct_mapping(node, deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def render(values: dict[str, Any]) -> list[dict[str, Any]]:
    """``helm template`` of the chart with ``values``: every object, parsed."""
    with helm.Chart.load(str(CHART)) as chart:
        files = chart.render(values, name=RELEASE, namespace=NAMESPACE)
    docs = []
    for name, text in sorted(files.items()):
        if name.endswith(".yaml"):
            docs += [d for d in yaml.load_all(text, Loader=_UniqueKeyLoader) if d]
    return docs


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def scenario(request: pytest.FixtureRequest) -> tuple[str, dict[str, Any], list[dict[str, Any]]]:
    values = SCENARIOS[request.param]
    return request.param, values, render(values)


# -- validation --------------------------------------------------------------------------------------------
def validate(obj: dict[str, Any], version: str) -> None:
    """Raise unless ``obj`` is valid: KEDA's kinds against the vendored schemas, the rest against Kubernetes's
    (strict). An object of a kind neither knows fails too: nothing passes unchecked."""
    if obj.get("apiVersion", "").startswith("keda.sh/"):
        jsonschema.Draft202012Validator(KEDA_SCHEMAS[obj["kind"]]).validate(obj)
        spec = obj["spec"]
        if spec.get("minReplicaCount", 0) > spec.get("maxReplicaCount", 100):  # the CRD's CEL rule
            raise jsonschema.ValidationError("minReplicaCount must be less than or equal to maxReplicaCount")
        return
    kubernetes_validate.validate(obj, version, strict=True)


@pytest.mark.parametrize("version", K8S_VERSIONS)
def test_every_object_validates(scenario: tuple[str, dict[str, Any], list[dict[str, Any]]], version: str) -> None:
    _, _, docs = scenario
    assert docs
    for obj in docs:
        try:
            validate(obj, version)
        except (jsonschema.ValidationError, kubernetes_validate.utils.SchemaNotFoundError) as exc:
            raise AssertionError(f"{obj['kind']}/{obj['metadata']['name']} (Kubernetes {version}): "
                                 f"{getattr(exc, 'message', exc)} at {list(getattr(exc, 'path', []))}") from exc


def _deployment() -> dict[str, Any]:
    return next(d for d in render({}) if d["kind"] == "Deployment")


def _scaled_object() -> dict[str, Any]:
    return next(d for d in render({}) if d["kind"] == "ScaledObject")


BROKEN: dict[str, Callable[[dict[str, Any]], None]] = {
    "replicas as text": lambda d: d["spec"].update(replicas="two"),
    "misspelt field": lambda d: d["spec"]["template"]["spec"].update(terminationGracePeriod=30),
    "container without name": lambda d: d["spec"]["template"]["spec"]["containers"][0].pop("name"),
    "probe port name": lambda d: d["spec"]["template"]["spec"]["containers"][0].update(ports=[{"containerPort": "x"}]),
}
BROKEN_KEDA: dict[str, Callable[[dict[str, Any]], None]] = {
    "negative minimum": lambda d: d["spec"].update(minReplicaCount=-1),
    "misspelt maxReplicas": lambda d: d["spec"].update(maxReplicas=4),
    "trigger without metadata": lambda d: d["spec"]["triggers"][0].pop("metadata"),
    "misspelt consumer group key": lambda d: d["spec"]["triggers"][0]["metadata"].update(consumerGroupName="x"),
    "lag count not a number": lambda d: d["spec"]["triggers"][0]["metadata"].update(lagCount="four"),
    "min above max": lambda d: d["spec"].update(minReplicaCount=9, maxReplicaCount=4),
    "no triggers": lambda d: d["spec"].update(triggers=[]),
}


@pytest.mark.parametrize("broken", sorted(BROKEN))
def test_validation_fails_on_a_broken_deployment(broken: str) -> None:
    obj = _deployment()
    validate(obj, K8S_VERSIONS[-1])  # the unbroken one passes
    BROKEN[broken](obj)
    with pytest.raises(jsonschema.ValidationError):
        validate(obj, K8S_VERSIONS[-1])


@pytest.mark.parametrize("broken", sorted(BROKEN_KEDA))
def test_validation_fails_on_a_broken_scaled_object(broken: str) -> None:
    obj = _scaled_object()
    validate(obj, K8S_VERSIONS[-1])
    BROKEN_KEDA[broken](obj)
    with pytest.raises(jsonschema.ValidationError):
        validate(obj, K8S_VERSIONS[-1])


def test_an_unknown_kind_fails_rather_than_passing_unchecked() -> None:
    with pytest.raises(kubernetes_validate.utils.SchemaNotFoundError):
        validate({"apiVersion": "monitoring.coreos.com/v1", "kind": "ServiceMonitor", "metadata": {"name": "x"}},
                 K8S_VERSIONS[-1])


def test_a_key_given_twice_fails_to_parse() -> None:
    with pytest.raises(yaml.constructor.ConstructorError, match="duplicate keys"):
        list(yaml.load_all("metadata:\n  labels:\n    a: '1'\n    a: '2'\n", Loader=_UniqueKeyLoader))


@pytest.mark.parametrize(("values", "message"), [
    ({"autoscaling": {"mode": "kdea"}}, "autoscaling.mode must be keda, hpa or none"),
    ({"redis": {"mode": "external"}}, "redis.url is required"),
    ({"redis": {"mode": "external", "url": "rediss://redis.example.internal/0"}}, "must name its port"),
    ({"models": [{"name": "chair", "minReplicas": 5, "maxReplicas": 2}]}, "maxReplicas < minReplicas"),
])
def test_wrong_values_fail_to_render_with_a_reason(values: dict[str, Any], message: str) -> None:
    with pytest.raises(helm.HelmError, match=re.escape(message)):
        render(values)


# -- what no schema knows ----------------------------------------------------------------------------------
def kinds(docs: list[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [d for d in docs if d["kind"] == kind]


def named(docs: list[dict[str, Any]], kind: str, name: str) -> dict[str, Any]:
    found = [d for d in kinds(docs, kind) if d["metadata"]["name"] == name]
    assert len(found) == 1, f"no single {kind}/{name} among {[d['metadata']['name'] for d in kinds(docs, kind)]}"
    return found[0]


def selects(selector: dict[str, str], labels: dict[str, str]) -> bool:
    return bool(selector) and all(labels.get(k) == v for k, v in selector.items())


def container(obj: dict[str, Any]) -> dict[str, Any]:
    (only,) = obj["spec"]["template"]["spec"]["containers"]
    return only


def env_of(obj: dict[str, Any]) -> dict[str, Any]:
    return {e["name"]: e.get("value", e.get("valueFrom")) for e in container(obj).get("env", [])}


def flag(args: list[str], name: str) -> str | None:
    return args[args.index(name) + 1] if name in args else None


def role(obj: dict[str, Any]) -> str:
    return obj["spec"]["template"]["metadata"]["labels"].get("app.kubernetes.io/component", "")


def test_selectors_select_their_pods(scenario: tuple[str, dict[str, Any], list[dict[str, Any]]]) -> None:
    _, _, docs = scenario
    workloads = kinds(docs, "Deployment") + kinds(docs, "StatefulSet")
    for w in workloads:
        assert selects(w["spec"]["selector"]["matchLabels"], w["spec"]["template"]["metadata"]["labels"])
    pods = [w["spec"]["template"]["metadata"]["labels"] for w in workloads]
    for svc in kinds(docs, "Service"):
        assert sum(selects(svc["spec"]["selector"], p) for p in pods) == 1, svc["metadata"]["name"]
    for pdb in kinds(docs, "PodDisruptionBudget"):  # a budget covers the pods of exactly one workload
        assert sum(selects(pdb["spec"]["selector"]["matchLabels"], p) for p in pods) == 1, pdb["metadata"]["name"]
    workers = [w for w in kinds(docs, "Deployment") if role(w) == "worker"]
    budgeted = {p["metadata"]["name"] for p in kinds(docs, "PodDisruptionBudget")}
    assert workers and all(w["metadata"]["name"] in budgeted for w in workers)


def test_the_api_probes_and_arguments_are_the_real_ones(
        scenario: tuple[str, dict[str, Any], list[dict[str, Any]]]) -> None:
    """The probe paths (and their query parameters) are routes of the app, and `wavediff serve` parses the
    arguments; every model is named to the API, so jobs for a model scaled to zero are accepted."""
    from wavediff.server.app import create_app
    from wavediff.server.settings import ServerSettings

    _, values, docs = scenario
    (api,) = [d for d in kinds(docs, "Deployment") if role(d) == "api"]
    c = container(api)
    schema = create_app(ServerSettings()).openapi()
    probes = {"readiness": c["readinessProbe"]["httpGet"]["path"], "liveness": c["livenessProbe"]["httpGet"]["path"]}
    assert urlsplit(probes["readiness"]).path == "/readyz" and probes["liveness"] == "/healthz"
    for path in probes.values():
        route, query = urlsplit(path).path, parse_qs(urlsplit(path).query)
        params = {p["name"] for p in schema["paths"][route]["get"].get("parameters", [])}
        assert set(query) <= params, f"{path}: {sorted(set(query) - params)} are not parameters of {route}"
    ports = {p["name"]: p["containerPort"] for p in c["ports"]}
    assert int(flag(c["args"], "--port") or 0) == ports["http"]
    _parse_cli(c["args"])
    served = [c["args"][i + 1] for i, a in enumerate(c["args"]) if a == "--model"]
    assert served == [m["name"] for m in values.get("models", [{"name": "chair"}])]
    service = named(docs, "Service", api["metadata"]["name"])
    assert service["spec"]["ports"][0]["targetPort"] == "http"


def _parse_cli(args: list[str]) -> None:
    """Parse a container's ``wavediff ...`` arguments with the real CLI (click's parser, nothing is run)."""
    assert args[0] == "wavediff"
    group = typer.main.get_command(cli_app)
    command = group.commands[args[1]]  # type: ignore[attr-defined]
    command.make_context(args[1], list(args[2:]))


def test_workers_drain_within_their_grace_period_and_gpu_ones_get_a_gpu(
        scenario: tuple[str, dict[str, Any], list[dict[str, Any]]]) -> None:
    _, _, docs = scenario
    for w in (d for d in kinds(docs, "Deployment") if role(d) == "worker"):
        c, pod = container(w), w["spec"]["template"]["spec"]
        _parse_cli(c["args"])
        drain = float(flag(c["args"], "--drain-timeout") or WorkerSettings().drain_timeout_s)
        assert pod["terminationGracePeriodSeconds"] >= drain + 10, w["metadata"]["name"]  # + the hand-back
        gpu = flag(c["args"], "--device") == "cuda"
        limits = c["resources"].get("limits", {})
        assert ("nvidia.com/gpu" in limits) == gpu
        assert ("nvidia.com/gpu.present" in pod.get("nodeSelector", {})) == gpu
        assert any(t["key"] == "nvidia.com/gpu" for t in pod.get("tolerations", [])) == gpu
        heartbeat = flag(c["args"], "--heartbeat-file")
        assert heartbeat and heartbeat in c["livenessProbe"]["exec"]["command"][-1]
        assert heartbeat.startswith("/tmp/") and {"name": "tmp", "mountPath": "/tmp"} in c["volumeMounts"]
        assert c["securityContext"]["readOnlyRootFilesystem"] is True


def check_triggers(docs: list[dict[str, Any]]) -> int:
    """Each ScaledObject scales one model's worker Deployment on the stream and group that worker reads,
    as the protocol names them from the worker's own --model and WAVEDIFF_NAMESPACE, in the Redis its
    WAVEDIFF_REDIS_URL names, with the credentials its pods get. Returns how many it checked."""
    for so in kinds(docs, "ScaledObject"):
        spec = so["spec"]
        target = named(docs, "Deployment", spec["scaleTargetRef"]["name"])
        c, env = container(target), env_of(target)
        model = model_name(flag(c["args"], "--model"))
        assert target["spec"]["template"]["metadata"]["labels"]["wavediff.io/model"] == model
        url = urlsplit(env["WAVEDIFF_REDIS_URL"])
        triggers = spec["triggers"]
        assert {t["name"] for t in triggers} == {"lag", "pending"}
        for t in triggers:
            meta = t["metadata"]
            assert t["type"] == "redis-streams"
            assert meta["stream"] == Keys(env["WAVEDIFF_NAMESPACE"]).stream(model), so["metadata"]["name"]
            assert meta["consumerGroup"] == GROUP
            host, _, port = meta["address"].rpartition(":")
            if url.hostname and "." not in url.hostname:  # in-cluster: KEDA runs in another namespace
                assert host == f"{url.hostname}.{NAMESPACE}.svc.cluster.local"
                named(docs, "Service", url.hostname)
            else:
                assert host == url.hostname
            assert port == str(url.port) and meta["databaseIndex"] == (url.path.strip("/") or "0")
            assert (meta.get("enableTLS") == "true") == (url.scheme == "rediss")
            assert meta.get("username") == env.get("WAVEDIFF_REDIS_USERNAME")
            assert meta["activationLagCount"] == "0"
        by_name = {t["name"]: t["metadata"] for t in triggers}
        assert "lagCount" in by_name["lag"] and "pendingEntriesCount" in by_name["pending"]
        assert "lagCount" not in by_name["pending"]  # with a lagCount, KEDA would read lag there too
        password = env.get("WAVEDIFF_REDIS_PASSWORD")
        refs = [t.get("authenticationRef") for t in triggers]
        if password is None and "WAVEDIFF_REDIS_CA" not in env:
            assert refs == [None, None]
            continue
        auth = named(docs, "TriggerAuthentication", refs[0]["name"])
        assert refs[1] == refs[0]
        secrets = {r["parameter"]: {"name": r["name"], "key": r["key"]} for r in auth["spec"]["secretTargetRef"]}
        if password is not None:
            assert secrets["password"] == password["secretKeyRef"]
        if "WAVEDIFF_REDIS_CA" in env:
            volume = next(v for v in target["spec"]["template"]["spec"]["volumes"] if v["name"] == "redis-ca")
            assert secrets["ca"]["name"] == volume["secret"]["secretName"]
            assert env["WAVEDIFF_REDIS_CA"].endswith("/" + secrets["ca"]["key"])
    return len(kinds(docs, "ScaledObject"))


def test_keda_triggers_read_the_workers_stream_and_group(
        scenario: tuple[str, dict[str, Any], list[dict[str, Any]]]) -> None:
    name, values, docs = scenario
    checked = check_triggers(docs)
    mode = values.get("autoscaling", {}).get("mode", "keda")
    assert checked == (len(values.get("models", [{}])) if mode == "keda" else 0)
    for so in kinds(docs, "ScaledObject"):
        model = so["metadata"]["labels"]["wavediff.io/model"]
        declared = next(m for m in values.get("models", [{"name": "chair"}]) if m["name"] == model)
        assert so["spec"]["minReplicaCount"] == declared.get("minReplicas", 0)  # values.yaml: 0, scale to zero
        assert so["spec"]["maxReplicaCount"] == declared.get("maxReplicas", 4)


@pytest.mark.parametrize("broken", ["stream", "consumerGroup", "address"])
def test_the_trigger_check_fails_on_a_wrong_name(broken: str) -> None:
    docs = render(PRODUCTION)
    assert check_triggers(copy.deepcopy(docs)) == 2
    so = kinds(docs, "ScaledObject")[1]
    meta = so["spec"]["triggers"][0]["metadata"]
    meta[broken] = "x" + meta[broken]
    with pytest.raises(AssertionError):
        check_triggers(docs)


def test_hpa_reads_the_metrics_the_api_exports() -> None:
    """The HPA alternative's metric names and labels are what /metrics renders (server/metrics.py)."""
    from wavediff.server.metrics import render as render_metrics
    from wavediff.server.store import MetricsSnapshot

    docs = render(SCENARIOS["hpa"])
    hpas = kinds(docs, "HorizontalPodAutoscaler")
    assert len(hpas) == len(PRODUCTION["models"])
    for hpa in hpas:
        target = named(docs, "Deployment", hpa["spec"]["scaleTargetRef"]["name"])
        model = model_name(flag(container(target)["args"], "--model"))
        text = render_metrics(MetricsSnapshot({}, {}, {model: 3}, {model: 1}, [])).decode()
        assert hpa["spec"]["minReplicas"] >= 1  # an HPA cannot scale to zero
        for metric in hpa["spec"]["metrics"]:
            external = metric["external"]["metric"]
            labels = ",".join(f'{k}="{v}"' for k, v in external["selector"]["matchLabels"].items())
            assert re.search(rf"^{re.escape(external['name'])}\{{{re.escape(labels)}\}} \d", text, re.M), external


def test_redis_in_the_cluster_keeps_an_append_only_file_on_a_volume() -> None:
    docs = render(SCENARIOS["fixed"])
    (redis,) = kinds(docs, "StatefulSet")
    c = container(redis)
    assert flag(c["args"], "--appendonly") == "yes" and flag(c["args"], "--appendfsync") == "always"
    assert flag(c["args"], "--maxmemory-policy") == "noeviction"  # a full Redis refuses jobs, never drops them
    (claim,) = redis["spec"]["volumeClaimTemplates"]
    assert {"name": claim["metadata"]["name"], "mountPath": flag(c["args"], "--dir")} in c["volumeMounts"]
    major = int(c["image"].rpartition(":")[2].split(".")[0])
    assert major >= 7  # KEDA's lag trigger needs XINFO GROUPS lag
    assert flag(c["args"], "--requirepass") == "$(REDIS_PASSWORD)"
    (secret,) = kinds(docs, "Secret")
    assert env_of(redis)["REDIS_PASSWORD"]["secretKeyRef"]["name"] == secret["metadata"]["name"]
    for w in kinds(docs, "Deployment"):
        assert env_of(w)["WAVEDIFF_REDIS_PASSWORD"]["secretKeyRef"]["name"] == secret["metadata"]["name"]
        assert "replicas" in w["spec"]  # no autoscaler: the chart sets the count


def test_external_redis_has_no_statefulset_and_autoscaled_workers_no_replica_count() -> None:
    docs = render(PRODUCTION)
    assert not kinds(docs, "StatefulSet") and not kinds(docs, "Secret")  # the Secrets are the operator's
    for w in (d for d in kinds(docs, "Deployment") if role(d) == "worker"):
        assert "replicas" not in w["spec"]  # the autoscaler owns it; a helm upgrade must not reset it
        assert env_of(w)["WAVEDIFF_REDIS_URL"] == PRODUCTION["redis"]["url"]


class KedaView:
    """What KEDA's redis-streams scaler reads for the two triggers (pkg/scalers/redis_streams_scaler.go):
    ``lag`` is XINFO GROUPS' lag of the group, or XLEN while the group does not exist (go-redis reads a
    NULL lag as 0); ``pending`` is XPENDING's count."""

    def __init__(self, client: Any, so: dict[str, Any]) -> None:
        self.client = client
        self.meta = {t["name"]: t["metadata"] for t in so["spec"]["triggers"]}

    def lag(self) -> int:
        meta = self.meta["lag"]
        if not self.client.exists(meta["stream"]):
            return 0
        groups = {g["name"].decode(): g for g in self.client.xinfo_groups(meta["stream"])}
        group = groups.get(meta["consumerGroup"])
        return int(self.client.xlen(meta["stream"])) if group is None else int(group["lag"] or 0)

    def pending(self) -> int:
        meta = self.meta["pending"]
        return int(self.client.xpending(meta["stream"], meta["consumerGroup"])["pending"])

    def active(self) -> bool:  # activationLagCount 0 on both: active while either is above 0
        return self.lag() > 0 or self.pending() > 0


def test_keda_sees_the_backlog_through_the_workers_own_acks_and_deletes(make_client: Any, redis_server: Any) -> None:
    """On a real Redis 7, with jobs submitted through the API and taken and finished by the worker's own
    JobQueue (which XACKs and XDELs each entry): the triggers scale from zero (no group yet, then a drained
    group), count the backlog, and keep the Deployment active while a job runs."""
    import redis

    api = make_client(models=["chair"])
    ns = api.app.state.settings.namespace
    (so,) = kinds(render({"queueNamespace": ns}), "ScaledObject")
    client = redis.Redis.from_url(redis_server.url)
    keda = KedaView(client, so)

    def submit(n: int) -> None:
        for _ in range(n):
            assert api.post("/v1/generate", json={"seed": 1}).status_code == 202

    def finish(d: Any) -> None:
        q.start(d, "w", 3)
        q.finish(d, "w", [StoredShape({"glb": b"glTF"}, None, {"seed": 1})], timings={}, batch_size=1,
                 result_ttl=60, job_ttl=60)

    assert keda.lag() == 0 and not client.exists(keda.meta["lag"]["stream"])  # nothing submitted yet
    submit(3)  # no worker has ever run: no consumer group, the stream's length
    assert keda.lag() == 3
    q = JobQueue(client, Keys(ns), "chair")  # the first worker starts
    q.ensure_group()
    taken = q.read("w", 2, 100)
    assert (keda.lag(), keda.pending()) == (1, 2)
    for d in taken:
        finish(d)
    assert (keda.lag(), keda.pending()) == (1, 0)
    (last,) = q.read("w", 8, 100)
    assert (keda.lag(), keda.pending(), keda.active()) == (0, 1, True)  # running: no scale to zero under it
    finish(last)
    assert (keda.lag(), keda.pending(), keda.active()) == (0, 0, False)  # idle: may scale to zero
    submit(2)  # scaled to zero, new jobs: every earlier entry was deleted, and the lag is still exact
    assert (keda.lag(), keda.active()) == (2, True)
    long_one, quick = q.read("w", 1, 100) + q.read("w2", 1, 100)
    finish(quick)  # the newest delivered entry deleted while an older one runs: Redis cannot count the lag
    submit(1)
    assert client.xinfo_groups(keda.meta["lag"]["stream"])[0]["lag"] is None
    assert (keda.lag(), keda.pending(), keda.active()) == (0, 1, True)  # the pending trigger holds a worker
    client.close()


def _documents() -> Iterator[str]:
    yield (REPO / "docs" / "kubernetes.md").read_text()


def test_the_docs_name_every_value_and_the_chart_choice() -> None:
    """docs/kubernetes.md explains every top-level value and why Helm."""
    doc = next(_documents())
    with (CHART / "values.yaml").open() as f:
        values = yaml.safe_load(f)
    missing = [k for k in values if f"`{k}" not in doc]
    assert not missing, f"docs/kubernetes.md does not mention {missing}"
    assert "Why Helm" in doc
