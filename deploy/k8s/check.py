#!/usr/bin/env python3
"""Checks what can be checked of deploy/k8s without a cluster: the base and the overlay render
(`kubectl kustomize`), every manifest parses, and the Kubernetes and compose deployments agree
on images, ports, probes and process arguments. Usage: deploy/k8s/check.py (needs PyYAML).
Where kubectl is missing, the kustomizations are rendered by the small renderer below, which
knows exactly the kustomize features deploy/k8s uses and refuses any other; where kubectl is
present, both render and must agree, which keeps the small renderer honest. Exits non-zero with
the disagreements listed."""
import copy, hashlib, json, shutil, subprocess, sys, pathlib, yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]
errors = []

KNOWN = {"apiVersion", "kind", "labels", "resources", "configMapGenerator", "images",
         "namespace", "replicas"}
CLUSTER_SCOPED = {"Namespace", "ClusterRole", "ClusterRoleBinding", "PersistentVolume",
                  "StorageClass", "CustomResourceDefinition"}

def pod_specs(d):
    spec = d.get("spec", {})
    if "template" in spec:
        yield spec["template"]["spec"]

def render_local(dir):
    """kustomize's semantics for the features we use: resources (files and directories),
    labels without selectors, configMapGenerator with files (the name gets a content-hash
    suffix and references follow it), images, namespace and replicas."""
    k = yaml.safe_load(open(dir / "kustomization.yaml"))
    unknown = set(k) - KNOWN
    if unknown:
        raise ValueError(f"{dir}: kustomize features the fallback renderer lacks: {sorted(unknown)}")
    docs, renamed = [], {}
    for r in k.get("resources", []):
        p = dir / r
        if p.is_dir():
            sub, sub_renamed = render_local(p)
            docs += sub; renamed.update(sub_renamed)
        else:
            docs += [d for d in yaml.safe_load_all(open(p)) if d]
    for g in k.get("configMapGenerator", []):
        data = {pathlib.Path(f).name: open(dir / f).read() for f in g.get("files", [])}
        digest = hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:10]
        cm = {"apiVersion": "v1", "kind": "ConfigMap", "data": data,
              "metadata": {"name": f"{g['name']}-{digest}"}}
        renamed[g["name"]] = cm["metadata"]["name"]
        docs.append(cm)
    for d in docs:
        for ps in pod_specs(d):
            for v in ps.get("volumes", []):
                if "configMap" in v and v["configMap"]["name"] in renamed:
                    v["configMap"]["name"] = renamed[v["configMap"]["name"]]
        for lab in k.get("labels", []):
            if lab.get("includeSelectors") or lab.get("includeTemplates"):
                raise ValueError(f"{dir}: labels on selectors or templates are not rendered here")
            d["metadata"].setdefault("labels", {}).update(lab["pairs"])
        for img in k.get("images", []):
            for ps in pod_specs(d):
                for c in ps.get("containers", []) + ps.get("initContainers", []):
                    name, _, _ = c["image"].partition(":")
                    if name == img["name"]:
                        c["image"] = f"{img.get('newName', name)}:{img['newTag']}"
        if "namespace" in k and d["kind"] not in CLUSTER_SCOPED:
            d["metadata"]["namespace"] = k["namespace"]
        for rep in k.get("replicas", []):
            if d["metadata"]["name"] == rep["name"] and "replicas" in d.get("spec", {}):
                d["spec"]["replicas"] = rep["count"]
    return docs, renamed

def normal(docs):
    """Documents in a comparable form: sorted, generated names without their hash suffix."""
    out = []
    for d in copy.deepcopy(docs):
        if d["kind"] == "ConfigMap":
            d["metadata"]["name"] = d["metadata"]["name"].rsplit("-", 1)[0]
        for ps in pod_specs(d):
            for v in ps.get("volumes", []):
                if "configMap" in v:
                    v["configMap"]["name"] = v["configMap"]["name"].rsplit("-", 1)[0]
        out.append(d)
    return sorted(out, key=lambda d: (d["kind"], d["metadata"]["name"]))

def render(path):
    try:
        local, _ = render_local(ROOT / path)
    except (ValueError, OSError, yaml.YAMLError) as e:
        errors.append(f"{path} does not render: {e}")
        return []
    if shutil.which("kubectl") is None:
        print(f"{path}: kubectl not found, rendered by the fallback renderer")
        return local
    out = subprocess.run(["kubectl", "kustomize", str(ROOT / path)], capture_output=True, text=True)
    if out.returncode != 0:
        errors.append(f"{path} does not render: {out.stderr.strip()}")
        return []
    docs = [d for d in yaml.safe_load_all(out.stdout) if d]
    if normal(docs) != normal(local):
        errors.append(f"{path}: kubectl kustomize and the fallback renderer disagree")
    return docs

def flag(args, name):
    return args[args.index(name) + 1] if name in args else None

def port(addr):
    return int(addr.rsplit(":", 1)[1]) if addr else None

base = render("deploy/k8s/base")
overlay = render("deploy/k8s/overlays/cluster")
compose = yaml.safe_load(open(ROOT / "deploy/docker-compose.yml"))
svc = compose["services"]

containers = {}
for d in base:
    if d["kind"] in ("Deployment", "StatefulSet"):
        for c in d["spec"]["template"]["spec"]["containers"]:
            containers[(d["metadata"]["name"], c["name"])] = c
want = {("hec-memory", "memory"): "memory", ("hec-memory", "actor-shm"): "actor-shm",
        ("hec-learner", "learner"): "learner", ("hec-actor-grpc", "actor"): "actor-grpc"}
compose_image = svc["memory"]["image"].split(":-", 1)[-1].rstrip("}")
for key, name in want.items():
    c = containers.get(key)
    if c is None:
        errors.append(f"no container {key} in the base"); continue
    if c["image"] != compose_image:
        errors.append(f"{key}: image {c['image']} but compose uses {compose_image}")
    args, cargs = c["args"], svc[name]["command"]
    if args[0] != cargs[0]:
        errors.append(f"{key}: runs `{args[0]}`, compose `{cargs[0]}`")
    for f in ("--transport", "--envs"):
        if flag(args, f) != flag(cargs, f):
            errors.append(f"{key}: {f} {flag(args, f)} but compose {flag(cargs, f)}")
    for f in ("--data-dir", "--checkpoint-dir"):
        if (f in cargs) != (f in args):
            errors.append(f"{key}: {f} in only one of compose and the base")
        mounts = [m["mountPath"] for m in c.get("volumeMounts", [])]
        if f in args and not any(flag(args, f).startswith(m + "/") for m in mounts):
            errors.append(f"{key}: {f} {flag(args, f)} is on no mounted volume")
    if ("--shm" in cargs) != ("--shm" in args) and name == "memory":
        errors.append(f"{key}: --shm differs from compose")
    listen, metrics = port(flag(args, "--listen")), port(flag(args, "--metrics"))
    declared = {p["containerPort"] for p in c.get("ports", [])}
    for p in (listen, metrics):
        if p and p not in declared:
            errors.append(f"{key}: listens on {p} but declares ports {sorted(declared)}")
    if listen:
        for probe in ("readinessProbe", "livenessProbe"):
            pp = c.get(probe, {}).get("grpc", {}).get("port")
            if pp != listen:
                errors.append(f"{key}: {probe} on {pp}, the gRPC server listens on {listen}")
        hc = svc[name].get("healthcheck", {}).get("test", [])
        if port(flag(hc, "--addr")) != port(flag(cargs, "--listen")) or port(flag(cargs, "--listen")) != listen:
            errors.append(f"{key}: compose healthcheck/listen ports disagree with k8s {listen}")
    if "resources" not in c or "limits" not in c["resources"]:
        errors.append(f"{key}: no resource requests and limits")
services = {d["metadata"]["name"]: {p["port"] for p in d["spec"]["ports"]} for d in base if d["kind"] == "Service"}
for host, p in (("hec-memory", 50051), ("hec-learner", 50052)):
    if p not in services.get(host, set()):
        errors.append(f"Service {host} lacks port {p}")
for (name, cname), c in containers.items():
    for a in c["args"]:
        if a.startswith("http://"):
            h, p = a[len("http://"):].rsplit(":", 1)
            if int(p) not in services.get(h, set()):
                errors.append(f"{name}/{cname} calls {a}, which no Service serves")
if not any(d["kind"] == "Namespace" for d in overlay):
    errors.append("the overlay sets no namespace")
for e in errors:
    print("error:", e)
print(f"{len(base)} base manifests, {len(overlay)} overlay manifests, {len(errors)} disagreements")
sys.exit(1 if errors else 0)
