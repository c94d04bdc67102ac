#!/usr/bin/python3
"""Validates the Kubernetes manifests of docker/k8s/ without a cluster and says what it checked.
Every check runs: a missing tool is an error naming the Debian package to install (all three
are in scripts/packages.txt), not a skip.

1. yamllint --strict (package yamllint);
2. cross-references that kubectl would only find on a live cluster, or not at all: selectors
   match pod labels, Services' target ports and probes' ports exist, every ConfigMap / Secret /
   volume / key that is mounted exists (ConfigMaps of kustomization.yaml's configMapGenerator
   included), config-file paths in args are mounted;
3. the topology: the reward-server replica names in labeler.conf match the StatefulSet's
   replicas; the ConfigMap ar3l-proxy's nginx.conf.in is exactly docker/scale/render-proxy-config's
   output for those replicas in order, routes by split_clients on `ar3l-session-id`, and passes
   `nginx -t` (when nginx is installed: scripts/scale-packages.txt; otherwise a note); the proxy
   Deployment mounts it where docker/scale/proxy-entrypoint.sh reads it, with its run directory
   on a writable volume;
4. the config files' keys are flags of the binaries (with --reward-server / --labeler);
5. a schema check of every object against the models of the Kubernetes Python client
   (package python3-kubernetes): unknown fields, wrong types, missing required fields;
6. `kubectl kustomize` renders docker/k8s (package kubernetes-client: Debian's kubectl 1.20,
   kustomize v2.0.3, the oldest in use) into the same objects, the generated ConfigMap under its
   plain name with the file's text.
`kubectl apply --dry-run=client` is not used: it needs the API server's discovery even for a
client-side dry run.
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
SCALE = os.path.join(os.path.dirname(HERE), "scale")
RENDERER = os.path.join(SCALE, "render-proxy-config")
ENTRYPOINT = os.path.join(SCALE, "proxy-entrypoint.sh")
PYTHON = "/usr/bin/python3"
SESSION_HEADER = "ar3l-session-id"
PROXY = "ar3l-proxy"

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
    docs.extend(generated_config_maps(report))
    return docs


def kustomization():
    import yaml
    with open(os.path.join(HERE, "kustomization.yaml"), encoding="utf-8") as f:
        return yaml.safe_load(f)


def generated_config_maps(report):
    """The ConfigMaps of kustomization.yaml's configMapGenerator, as kustomize makes them (with
    generatorOptions.disableNameSuffixHash, which proxy.yaml's reference by name relies on)."""
    kust = kustomization()
    options = kust.get("generatorOptions", {})
    for generator in kust.get("configMapGenerator", []):
        where = f"kustomization.yaml: configMapGenerator ConfigMap/{generator['name']}"
        if not options.get("disableNameSuffixHash"):
            report.error(where, "needs generatorOptions.disableNameSuffixHash: the manifests "
                         "refer to it by its plain name")
        data = {}
        for entry in generator.get("files", []):
            key, _, path = entry.rpartition("=")
            with open(os.path.join(HERE, path), encoding="utf-8") as f:
                data[key or os.path.basename(path)] = f.read()
        for entry in generator.get("literals", []):
            key, _, value = entry.partition("=")
            data[key] = value
        metadata = {"name": generator["name"], "namespace": kust.get("namespace", "default")}
        if options.get("labels"):
            metadata["labels"] = dict(options["labels"])
        yield where, {"apiVersion": "v1", "kind": "ConfigMap", "metadata": metadata, "data": data}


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
    """Replica names in labeler.conf and in the proxy's nginx config; the proxy's config and
    its mount."""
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

    deployment = by_kind.get("Deployment", {}).get(PROXY)
    config_map = by_kind.get("ConfigMap", {}).get(PROXY)
    if deployment is None or config_map is None or PROXY not in by_kind.get("Service", {}):
        report.error("proxy.yaml", f"needs Deployment, Service and ConfigMap {PROXY}")
        return
    with open(ENTRYPOINT, encoding="utf-8") as f:
        entrypoint = f.read()
    default_conf = re.search(r'\$\{AR3L_PROXY_CONF:-([^}]+)\}', entrypoint).group(1)
    run_dir = re.search(r"^run=(\S+)$", entrypoint, flags=re.MULTILINE).group(1)
    container = deployment["spec"]["template"]["spec"]["containers"][0]
    proxy_port = next(p["containerPort"] for p in container["ports"] if p["name"] == "grpc")
    text = config_map["data"].get("nginx.conf.in", "")

    with tempfile.TemporaryDirectory() as tmp:
        rendered_path = os.path.join(tmp, "nginx.conf.in")
        command = [PYTHON, RENDERER, "--listen", f"0.0.0.0:{proxy_port}", "--resolver",
                   "@NAMESERVER@", "--run-dir", run_dir, "--out", rendered_path] + expected
        result = subprocess.run(command, capture_output=True, text=True, timeout=60)
        if result.returncode != 0:
            report.error("render-proxy-config", result.stderr.strip())
            return
        with open(rendered_path, encoding="utf-8") as f:
            rendered = f.read()
        if text != rendered:
            shown = command[1:]
            shown[shown.index(rendered_path)] = os.path.join(HERE, "proxy-nginx.conf.in")
            report.error(f"ConfigMap/{PROXY}", "nginx.conf.in is not what docker/scale/"
                         "render-proxy-config makes of the StatefulSet's replicas; write it "
                         f"with\n    {' '.join(shown)}")
        header = SESSION_HEADER.replace("-", "_")
        if f'split_clients "${{http_{header}}}"' not in text:
            report.error(f"ConfigMap/{PROXY}", f"nginx.conf.in must route by split_clients "
                         f"on {SESSION_HEADER}")
        nginx_note = check_nginx(text, run_dir, tmp, report)

    env = {e["name"]: e.get("value") for e in container.get("env", [])}
    conf_path = env.get("AR3L_PROXY_CONF") or default_conf
    spec = deployment["spec"]["template"]["spec"]
    volumes = {v["name"]: v for v in spec.get("volumes", [])}
    mounts = container.get("volumeMounts", [])
    mount = mounted_from(conf_path, mounts, volumes)
    if mount is None:
        report.error(f"Deployment/{PROXY}", f"{conf_path} (read by the entrypoint) is not mounted "
                     f"from ConfigMap {PROXY} key nginx.conf.in")
    if container.get("securityContext", {}).get("readOnlyRootFilesystem"):
        writable = [m for m in mounts if "emptyDir" in volumes.get(m["name"], {})
                    and (run_dir + "/").startswith(m["mountPath"].rstrip("/") + "/")]
        if not writable:
            report.error(f"Deployment/{PROXY}", f"read-only root filesystem but the entrypoint's "
                         f"{run_dir} is on no emptyDir")
    report.note(f"topology checked: {replicas} reward replicas in the StatefulSet, labeler.conf "
                f"and ConfigMap/{PROXY} (render-proxy-config's output, split_clients on "
                f"{SESSION_HEADER}), mounted at {conf_path} with {run_dir} writable")
    report.note(nginx_note)


def mounted_from(path, mounts, volumes):
    """The (ConfigMap name, key) mounted at `path`, if a ConfigMap volume is."""
    for mount in mounts:
        prefix = mount["mountPath"].rstrip("/") + "/"
        source = volumes.get(mount["name"], {}).get("configMap")
        if source is None:
            continue
        if mount.get("subPath"):
            if mount["mountPath"] == path and source["name"] == PROXY:
                return mount
            continue
        if not path.startswith(prefix) or source["name"] != PROXY:
            continue
        relative = path[len(prefix):]
        items = {i["path"]: i["key"] for i in source.get("items", [])}
        if items.get(relative, relative if not items else None) == "nginx.conf.in":
            return mount
    return None


def check_nginx(text, run_dir, tmp, report):
    """nginx -t on the config as the entrypoint fills it in (a local nameserver, the run
    directory in `tmp`)."""
    nginx = shutil.which("nginx") or next(
        (p for p in ("/usr/sbin/nginx",) if os.access(p, os.X_OK)), None)
    if nginx is None:
        return ("nginx -t not run: nginx is not installed (nginx-light, "
                "scripts/scale-packages.txt)")
    run = os.path.join(tmp, "run")
    for sub in ("body", "proxy", "fastcgi", "uwsgi", "scgi"):
        os.makedirs(os.path.join(run, sub))
    conf = os.path.join(run, "nginx.conf")
    with open(conf, "w", encoding="utf-8") as f:
        f.write(text.replace("@NAMESERVER@", "127.0.0.1").replace(run_dir, run))
    result = subprocess.run([nginx, "-e", "stderr", "-t", "-c", conf], capture_output=True,
                            text=True, timeout=60)
    if result.returncode != 0:
        report.error(f"ConfigMap/{PROXY}", f"nginx -t: {result.stderr.strip()}")
    version = re.search(r"nginx/(\S+)", subprocess.run(
        [nginx, "-v"], capture_output=True, text=True).stderr)
    return f"nginx -t ({nginx} {version.group(1) if version else '?'}) on nginx.conf.in: " \
        + ("ok" if result.returncode == 0 else "failed")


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
        report.error("schema check", "the Kubernetes Python client is not installed "
                     "(apt-get install python3-kubernetes; scripts/packages.txt)")
        return
    api = client.ApiClient()
    count = 0
    for where, doc in docs:
        model = MODELS.get((doc["apiVersion"], doc["kind"]))
        if model is None:
            report.note(f"no schema check for {where} ({doc['apiVersion']}: a CRD, not in the client)")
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


def check_kustomize(docs, kubectl, report):
    import yaml
    kubectl = kubectl or shutil.which("kubectl")
    if kubectl is None:
        report.error("kubectl kustomize", "kubectl is not installed (apt-get install "
                     "kubernetes-client; scripts/packages.txt)")
        return
    env = dict(os.environ, KUBECONFIG=os.devnull)
    version = subprocess.run([kubectl, "version", "--client", "-o", "json"], capture_output=True,
                             text=True, env=env, timeout=60)
    try:
        info = json.loads(version.stdout)
        version = info["clientVersion"]["gitVersion"]
        if "kustomizeVersion" in info:
            version += f", kustomize {info['kustomizeVersion']}"
    except (ValueError, KeyError):
        version = "version ?"
    result = subprocess.run([kubectl, "kustomize", HERE], capture_output=True, text=True,
                            env=env, timeout=120)
    if result.returncode != 0:
        report.error("kustomization.yaml", f"kubectl kustomize failed: {result.stderr.strip()}")
        return
    rendered = {(d["kind"], d["metadata"]["name"]): d
                for d in yaml.safe_load_all(result.stdout) if d}
    resources = set(kustomization().get("resources", []))
    wanted = {(d["kind"], d["metadata"]["name"]): d for where, d in docs
              if where.split(":")[0] in resources or where.startswith("kustomization.yaml")}
    if set(rendered) != set(wanted):
        report.error("kubectl kustomize", f"renders {sorted(rendered)}, the manifests are "
                     f"{sorted(wanted)}")
    for key, doc in wanted.items():
        if doc["kind"] == "ConfigMap" and key in rendered and \
                rendered[key].get("data") != doc.get("data"):
            report.error("kubectl kustomize", f"ConfigMap/{key[1]}: rendered data differ from "
                         "the files")
    report.note(f"kubectl kustomize ({kubectl}, {version}) rendered {len(rendered)} objects, "
                "the manifests' and the generated ConfigMap's")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--reward-server", help="ar3l-reward-server binary, to check config keys")
    parser.add_argument("--labeler", help="ar3l-labeler binary, to check config keys")
    parser.add_argument("--kubectl", help="kubectl to run `kubectl kustomize` with (default: "
                        "the one on PATH)")
    args = parser.parse_args()

    yamllint = shutil.which("yamllint")
    if yamllint is None:
        print("validate: yamllint is not installed (apt-get install yamllint; "
              "scripts/packages.txt)", file=sys.stderr)
        return 1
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
    check_kustomize(docs, args.kubectl, report)
    for note in report.notes:
        print("validate:", note)
    if report.errors:
        print("validate: errors:\n  " + "\n  ".join(report.errors), file=sys.stderr)
        return 1
    print(f"validate: {len(docs)} objects in docker/k8s: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
