#!/usr/bin/python3
"""Validates the Kubernetes manifests of docker/k8s/ without a cluster, as far as the tools at
hand allow, and says what it checked:

1. yamllint (required: exit 77, "skipped", when it is not installed);
2. cross-references that kubectl would only find on a live cluster, or not at all: selectors
   match pod labels, Services' target ports and probes' ports exist, every ConfigMap / Secret /
   volume / key that is mounted exists, config-file paths in args are mounted, the reward-server
   replica names in labeler.conf and in the Envoy config match the StatefulSet's replicas,
   Envoy's route hashes on `ar3l-session-id` and names a defined cluster;
3. the config files' keys are flags of the binaries (with --reward-server / --labeler);
4. a schema check of every object against the models of the Kubernetes Python client
   (python3-kubernetes; skipped when absent): unknown fields, wrong types, missing required
   fields;
5. `kubectl kustomize` renders docker/k8s (skipped without kubectl).
`kubectl apply --dry-run=client` is not used: it needs the API server's discovery even for a
client-side dry run.
"""
import argparse
import os
import re
import shutil
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SKIP = 77
SESSION_HEADER = "ar3l-session-id"

# (apiVersion, kind) -> model class of the Kubernetes Python client. Debian's python3-kubernetes
# 22 knows API 1.22: autoscaling/v2 (GA in 1.23) is checked against v2beta2, field-compatible for
# what these manifests use; probe `grpc` (1.24+) is not in its models.
MODELS = {
    ("v1", "Namespace"): "V1Namespace",
    ("v1", "Secret"): "V1Secret",
    ("v1", "ConfigMap"): "V1ConfigMap",
    ("v1", "Service"): "V1Service",
    ("apps/v1", "StatefulSet"): "V1StatefulSet",
    ("apps/v1", "Deployment"): "V1Deployment",
    ("autoscaling/v2", "HorizontalPodAutoscaler"): "V2beta2HorizontalPodAutoscaler",
}
NEWER_THAN_CLIENT = {("V1Probe", "grpc")}


class Report:
    def __init__(self):
        self.errors, self.notes = [], []

    def error(self, where, message):
        self.errors.append(f"{where}: {message}")

    def note(self, message):
        self.notes.append(message)


def load_manifests(report):
    import yaml
    docs = []
    for root, _, files in os.walk(HERE):
        for name in sorted(files):
            if not name.endswith(".yaml") or name == "kustomization.yaml":
                continue
            path = os.path.join(root, name)
            with open(path, encoding="utf-8") as f:
                for doc in yaml.safe_load_all(f):
                    if doc is None:
                        continue
                    where = f"{os.path.relpath(path, HERE)}: {doc.get('kind')}/" \
                            f"{doc.get('metadata', {}).get('name')}"
                    for key in ("apiVersion", "kind", "metadata"):
                        if key not in doc:
                            report.error(where, f"no {key}")
                    docs.append((where, doc))
    return docs


def pod_specs(docs):
    for where, doc in docs:
        if doc.get("kind") in ("Deployment", "StatefulSet"):
            yield where, doc, doc["spec"]["template"]


def check_references(docs, report):
    by_kind = {}
    for where, doc in docs:
        by_kind.setdefault(doc["kind"], {})[doc["metadata"]["name"]] = doc
    config_maps = by_kind.get("ConfigMap", {})
    secrets = by_kind.get("Secret", {})
    checked = 0

    for where, doc, template in pod_specs(docs):
        labels = template["metadata"].get("labels", {})
        for key, value in doc["spec"]["selector"]["matchLabels"].items():
            if labels.get(key) != value:
                report.error(where, f"selector {key}={value} does not match the pod labels")
        spec = template["spec"]
        volumes = {v["name"]: v for v in spec.get("volumes", [])}
        claims = {c["metadata"]["name"] for c in doc["spec"].get("volumeClaimTemplates", [])}
        for volume in volumes.values():
            if "configMap" in volume:
                source, store, data_keys = volume["configMap"]["name"], config_maps, "data"
            elif "secret" in volume:
                source, store, data_keys = volume["secret"]["secretName"], secrets, "stringData"
            else:
                continue
            if source not in store:
                report.error(where, f"volume {volume['name']}: {source} is not defined here")
                continue
            keys = set(store[source].get(data_keys, {})) | set(store[source].get("data", {}))
            for item in (volume.get("configMap") or volume.get("secret")).get("items", []):
                if item["key"] not in keys:
                    report.error(where, f"volume {volume['name']}: no key {item['key']} in {source}")
        for container in spec["containers"]:
            ports = {p.get("name"): p["containerPort"] for p in container.get("ports", [])}
            mounts = container.get("volumeMounts", [])
            for mount in mounts:
                if mount["name"] not in volumes and mount["name"] not in claims:
                    report.error(where, f"volumeMount {mount['name']} has no volume")
            for probe_name in ("readinessProbe", "livenessProbe", "startupProbe"):
                probe = container.get(probe_name)
                if not probe:
                    continue
                for kind in ("httpGet", "tcpSocket", "grpc"):
                    if kind in probe:
                        port = probe[kind]["port"]
                        if port not in ports and port not in ports.values():
                            report.error(where, f"{probe_name}.{kind}: port {port} is not a "
                                         "container port")
            for arg in container.get("args", []):
                if arg.startswith("/"):
                    check_mounted_path(where, arg, mounts, volumes, report)
            checked += 1

    for name, service in by_kind.get("Service", {}).items():
        selector = service["spec"].get("selector", {})
        matching = [t for _, _, t in pod_specs(docs)
                    if all(t["metadata"].get("labels", {}).get(k) == v for k, v in selector.items())]
        if not matching:
            report.error(f"Service/{name}", "its selector matches no pod template")
            continue
        port_names = {p.get("name") for t in matching for c in t["spec"]["containers"]
                      for p in c.get("ports", [])}
        for port in service["spec"]["ports"]:
            target = port.get("targetPort")
            if isinstance(target, str) and target not in port_names:
                report.error(f"Service/{name}", f"targetPort {target} is not a container port")
    for name, sts in by_kind.get("StatefulSet", {}).items():
        service = by_kind.get("Service", {}).get(sts["spec"]["serviceName"])
        if service is None or service["spec"].get("clusterIP") != "None":
            report.error(f"StatefulSet/{name}", "serviceName must name a headless Service here")
    for name, hpa in by_kind.get("HorizontalPodAutoscaler", {}).items():
        target = hpa["spec"]["scaleTargetRef"]
        if target["name"] not in by_kind.get(target["kind"], {}):
            report.error(f"HorizontalPodAutoscaler/{name}", f"{target['kind']}/{target['name']} "
                         "is not defined here")
    report.note(f"cross-references of {checked} containers, {len(by_kind.get('Service', {}))} "
                f"Services, {len(by_kind.get('HorizontalPodAutoscaler', {}))} HPA checked")
    return by_kind


def check_mounted_path(where, path, mounts, volumes, report):
    for mount in mounts:
        prefix = mount["mountPath"].rstrip("/") + "/"
        if path.startswith(prefix):
            volume = volumes.get(mount["name"], {})
            source = volume.get("configMap") or volume.get("secret") or {}
            items = [i["path"] for i in source.get("items", [])]
            if items and path[len(prefix):] not in items:
                report.error(where, f"{path}: not among the items mounted at {mount['mountPath']}")
            return
    report.error(where, f"{path}: not under any volumeMount")


def config_lines(text):
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            key, _, value = line.partition("=")
            yield key.strip(), value.strip()


def check_topology(by_kind, report):
    """Replica names in labeler.conf and Envoy, and Envoy's routing."""
    import yaml
    sts = by_kind["StatefulSet"]["ar3l-reward"]
    namespace = sts["metadata"]["namespace"]
    service = sts["spec"]["serviceName"]
    port = next(p["containerPort"] for p in sts["spec"]["template"]["spec"]["containers"][0]["ports"]
                if p["name"] == "grpc")
    replicas = sts["spec"]["replicas"]
    expected = [f"{sts['metadata']['name']}-{i}.{service}.{namespace}.svc.cluster.local:{port}"
                for i in range(replicas)]

    labeler_conf = by_kind["ConfigMap"]["ar3l-config"]["data"]["labeler.conf"]
    listed = [v for k, v in config_lines(labeler_conf) if k == "reward-server"]
    if listed != expected:
        report.error("labeler.conf", f"reward-server lines {listed} != the StatefulSet's "
                     f"{replicas} replicas {expected}")

    envoy = yaml.safe_load(by_kind["ConfigMap"]["ar3l-envoy"]["data"]["envoy.yaml"])
    clusters = {c["name"]: c for c in envoy["static_resources"]["clusters"]}
    for listener in envoy["static_resources"]["listeners"]:
        for chain in listener["filter_chains"]:
            for filt in chain["filters"]:
                hcm = filt["typed_config"]
                for host in hcm["route_config"]["virtual_hosts"]:
                    for route in host["routes"]:
                        action = route["route"]
                        if action["cluster"] not in clusters:
                            report.error("envoy.yaml", f"route to unknown cluster {action['cluster']}")
                        headers = [h["header"]["header_name"] for h in action.get("hash_policy", [])
                                   if "header" in h]
                        if headers != [SESSION_HEADER]:
                            report.error("envoy.yaml", f"route must hash on {SESSION_HEADER}, "
                                         f"hashes on {headers}")
                        if action.get("timeout") != "0s":
                            report.error("envoy.yaml", "route timeout must be 0s (long streams)")
    cluster = clusters.get("ar3l_reward", {})
    if cluster.get("lb_policy") not in ("RING_HASH", "MAGLEV"):
        report.error("envoy.yaml", "ar3l_reward needs a consistent-hash lb_policy")
    endpoints = [e["endpoint"] for group in cluster["load_assignment"]["endpoints"]
                 for e in group["lb_endpoints"]]
    addresses = [f"{e['address']['socket_address']['address']}:"
                 f"{e['address']['socket_address']['port_value']}" for e in endpoints]
    if addresses != expected:
        report.error("envoy.yaml", f"endpoints {addresses} != the StatefulSet's replicas {expected}")
    if [e.get("hostname") for e in endpoints] != [a.split(".")[0] for a in expected]:
        report.error("envoy.yaml", "endpoint hostnames must be the pod names (stable hashing)")
    report.note(f"topology checked: {replicas} reward replicas in the StatefulSet, labeler.conf "
                "and Envoy's endpoints; Envoy's route, hash header and timeout")


def check_flags(by_kind, reward_server, labeler, report):
    data = by_kind["ConfigMap"]["ar3l-config"]["data"]
    secrets = by_kind["Secret"]["ar3l-secrets"]["stringData"]
    for name, command in (("reward.conf", [reward_server, "--help"]),
                          ("labeler.conf", [labeler, "serve", "--help"])):
        help_text = subprocess.run(command, capture_output=True, text=True, timeout=60).stdout
        flags = set(re.findall(r"--([a-z][a-z0-9-]*)", help_text))
        for key, value in config_lines(data[name]):
            if key not in flags:
                report.error(name, f"{key} is not a flag of {' '.join(command[:-1])}")
            if value.startswith("/run/secrets/ar3l/") and value.split("/")[-1] not in secrets:
                report.error(name, f"{value}: no such key in Secret ar3l-secrets")
    report.note("config-file keys checked against the built binaries' --help")


def check_schema(docs, report):
    try:
        from kubernetes import client
    except ImportError:
        report.note("schema check skipped: python3-kubernetes is not installed")
        return
    api = client.ApiClient()
    count = 0
    for where, doc in docs:
        model = MODELS.get((doc["apiVersion"], doc["kind"]))
        if model is None:
            report.note(f"schema check skipped for {where} ({doc['apiVersion']}, a CRD)")
            continue
        walk(client, doc, model, where, report)
        try:
            api._ApiClient__deserialize(doc, model)  # raises on missing required fields
        except (ValueError, TypeError) as e:
            report.error(where, f"schema: {e}")
        count += 1
    version = getattr(__import__("kubernetes"), "__version__", "?")
    report.note(f"schema check of {count} objects against python3-kubernetes {version} models "
                "(API 1.22; autoscaling/v2 as v2beta2; probe grpc not in these models)")


def walk(client, value, type_name, where, report):
    if type_name.startswith("list["):
        if not isinstance(value, list):
            report.error(where, f"expected a list, got {value!r}")
            return
        for i, item in enumerate(value):
            walk(client, item, type_name[5:-1], f"{where}[{i}]", report)
        return
    if type_name.startswith("dict("):
        if not isinstance(value, dict):
            report.error(where, f"expected a map, got {value!r}")
            return
        inner = type_name[type_name.index(",") + 1:-1].strip()
        for key, item in value.items():
            walk(client, item, inner, f"{where}.{key}", report)
        return
    scalars = {"str": (str,), "int": (int,), "bool": (bool,), "float": (int, float),
               "datetime": (str,), "date": (str,)}
    if type_name == "object":
        return
    if type_name in scalars:
        ok = isinstance(value, scalars[type_name]) and not (
            type_name in ("int", "float") and isinstance(value, bool))
        if not ok:
            report.error(where, f"expected {type_name}, got {value!r}")
        return
    model = getattr(client, type_name)
    if not isinstance(value, dict):
        report.error(where, f"expected a {type_name} object, got {value!r}")
        return
    by_json = {json_key: attr for attr, json_key in model.attribute_map.items()}
    for key, item in value.items():
        if key not in by_json:
            if (type_name, key) not in NEWER_THAN_CLIENT:
                report.error(where, f"unknown field {key!r} for {type_name}")
            continue
        walk(client, item, model.openapi_types[by_json[key]], f"{where}.{key}", report)


def check_kustomize(report):
    kubectl = shutil.which("kubectl")
    if kubectl is None:
        report.note("kubectl kustomize skipped: kubectl is not installed")
        return
    env = dict(os.environ, KUBECONFIG=os.devnull)
    result = subprocess.run([kubectl, "kustomize", HERE], capture_output=True, text=True,
                            env=env, timeout=120)
    if result.returncode != 0:
        report.error("kustomization.yaml", f"kubectl kustomize failed: {result.stderr.strip()}")
        return
    objects = len(re.findall(r"^kind: ", result.stdout, flags=re.MULTILINE))
    report.note(f"kubectl kustomize ({kubectl}) rendered {objects} objects")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reward-server", help="ar3l-reward-server binary, to check config keys")
    parser.add_argument("--labeler", help="ar3l-labeler binary, to check config keys")
    args = parser.parse_args()

    yamllint = shutil.which("yamllint")
    if yamllint is None:
        print("validate: skipped: yamllint is not installed (apt-get install yamllint)")
        return SKIP
    lint = subprocess.run([yamllint, "--strict", "-c", os.path.join(HERE, ".yamllint"), HERE])
    if lint.returncode != 0:
        print("validate: yamllint failed", file=sys.stderr)
        return 1
    report = Report()
    report.note("yamllint --strict: ok")
    docs = load_manifests(report)
    by_kind = check_references(docs, report)
    check_topology(by_kind, report)
    if args.reward_server and args.labeler:
        check_flags(by_kind, args.reward_server, args.labeler, report)
    check_schema(docs, report)
    check_kustomize(report)
    for note in report.notes:
        print("validate:", note)
    if report.errors:
        print("validate: errors:\n  " + "\n  ".join(report.errors), file=sys.stderr)
        return 1
    print(f"validate: {len(docs)} objects in docker/k8s: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
