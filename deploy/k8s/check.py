#!/usr/bin/env python3
"""Checks what can be checked of deploy/ without a cluster: the base and the overlay render
(`kubectl kustomize`), every manifest parses, the Kubernetes and compose deployments agree on
images, ports, probes and process arguments, and the manifests keep the deployment's rules
(one memory and one learner on volume claims, windows and memory sized from
`hec config --resources`, tokens and TLS, NetworkPolicies, Pod Security "restricted", labels,
monitoring, the shape-change Job); docs/deploy.md explains each.

Usage: deploy/k8s/check.py            (needs PyYAML)
       deploy/k8s/check.py --sizing   (print the sizes that hec.toml asks for, and stop)
The sizes come from `cargo run --quiet --bin hec -- config --config deploy/k8s/base/hec.toml
--resources`, or from `$HEC_BIN config …` when HEC_BIN names a built hec.
Where kubectl is missing, the kustomizations are rendered by the small renderer below, which
knows exactly the kustomize features deploy/k8s uses and refuses any other; where kubectl is
present, both render and must agree, which keeps the small renderer honest. Exits non-zero with
the disagreements listed."""
import copy, hashlib, json, math, os, re, shutil, subprocess, sys, pathlib, yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]
errors = []

KNOWN = {"apiVersion", "kind", "labels", "resources", "configMapGenerator", "images",
         "namespace", "replicas"}
CLUSTER_SCOPED = {"Namespace", "ClusterRole", "ClusterRoleBinding", "PersistentVolume",
                  "StorageClass", "CustomResourceDefinition"}
WORKLOADS = ("Deployment", "StatefulSet", "Job")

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

# --- small helpers ---------------------------------------------------------------------------

def flag(args, name):
    return args[args.index(name) + 1] if name in args and args.index(name) + 1 < len(args) else None

def port(addr):
    return int(addr.rsplit(":", 1)[1]) if addr else None

def url(a):
    """(scheme, host, port) of an http(s)://host:port argument, else None."""
    m = re.fullmatch(r"(https?)://([^/:]+):(\d+)/?", a or "")
    return (m[1], m[2], int(m[3])) if m else None

def find(docs, kind, name):
    return next((d for d in docs if d["kind"] == kind and d["metadata"]["name"] == name), None)

def containers_of(ps):
    return ps.get("containers", []) + ps.get("initContainers", [])

def env_of(c):
    return {e["name"]: e.get("value") for e in c.get("env", [])}

def quantity(q):
    """A Kubernetes quantity (cpu or bytes) as a float."""
    s = str(q)
    units = {"Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40,
             "k": 1e3, "M": 1e6, "G": 1e9, "T": 1e12, "m": 1e-3}
    for u in sorted(units, key=len, reverse=True):
        if s.endswith(u):
            return float(s[:-len(u)]) * units[u]
    return float(s)

def duration(s):
    """A compose duration ("120s", "10m", "1m30s", "1h", "500ms") in seconds."""
    s = str(s).strip()
    parts = re.findall(r"(\d+(?:\.\d+)?)(ms|us|h|m|s)", s)
    if not parts or "".join(n + u for n, u in parts) != s:
        raise ValueError(f"not a compose duration: {s!r}")
    scale = {"h": 3600, "m": 60, "s": 1, "ms": 1e-3, "us": 1e-6}
    return sum(float(n) * scale[u] for n, u in parts)

def matches(selector, labels):
    """A label selector (matchLabels, matchExpressions) against a set of labels."""
    if selector is None:
        return False
    for k, v in (selector.get("matchLabels") or {}).items():
        if labels.get(k) != v:
            return False
    for e in selector.get("matchExpressions") or []:
        k, op, vals = e["key"], e["operator"], e.get("values", [])
        if op == "In" and labels.get(k) not in vals: return False
        if op == "NotIn" and labels.get(k) in vals: return False
        if op == "Exists" and k not in labels: return False
        if op == "DoesNotExist" and k in labels: return False
    return True

def file_source(ps, c, path):
    """Which volume a file path in container c comes from: (volume, key) where key is the
    Secret's or ConfigMap's key (through items), or (volume, relative path) otherwise."""
    best = None
    for m in c.get("volumeMounts", []):
        mp = m["mountPath"].rstrip("/")
        if path.startswith(mp + "/") and (best is None or len(mp) > len(best["mountPath"])):
            best = m
    if best is None:
        return None, None
    vol = next((v for v in ps.get("volumes", []) if v["name"] == best["name"]), None)
    rel = path[len(best["mountPath"].rstrip("/")) + 1:]
    src = (vol or {}).get("secret") or (vol or {}).get("configMap")
    if src and "items" in src:
        key = next((i["key"] for i in src["items"] if i["path"] == rel), None)
        return vol, key
    return vol, rel

def secret_of(vol):
    return (vol or {}).get("secret", {}).get("secretName")

# --- hec config --resources ----------------------------------------------------------------------

RESOURCE_KEYS = {"memory_capacity", "obs_dim", "action_dim", "memory_server"}
SERVER_KEYS = {"bytes_per_transition", "table_bytes", "snapshot_bytes", "peak_bytes",
               "recommended_bytes", "recovery_seconds", "snapshot_seconds"}

def hec_resources():
    """The JSON of `hec config --config deploy/k8s/base/hec.toml --resources`, or an error."""
    hec = os.environ.get("HEC_BIN")
    cmd = [hec] if hec else ["cargo", "run", "--quiet", "--bin", "hec", "--"]
    cmd += ["config", "--config", "deploy/k8s/base/hec.toml", "--resources"]
    try:
        out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=3600)
    except (OSError, subprocess.TimeoutExpired) as e:
        return None, f"hec config --resources unavailable: `{' '.join(cmd)}`: {e}"
    if out.returncode != 0:
        tail = " / ".join(l.strip() for l in out.stderr.strip().splitlines()[-3:])
        return None, (f"hec config --resources unavailable: `{' '.join(cmd)}` exited "
                      f"{out.returncode}: {tail}")
    try:
        r = json.loads(out.stdout)
        if set(r) != RESOURCE_KEYS or set(r["memory_server"]) != SERVER_KEYS:
            raise ValueError(f"keys {sorted(r)} / {sorted(r.get('memory_server', {}))}")
    except (ValueError, TypeError, AttributeError) as e:
        return None, f"hec config --resources unavailable: unexpected output ({e}): {out.stdout[:200]!r}"
    return r, None

def limit_for(recommended):
    """The documented formula: recommended_bytes rounded up to a whole 64 MiB, in Mi."""
    return math.ceil(recommended / 2**26) * 64

if "--sizing" in sys.argv[1:]:
    r, err = hec_resources()
    if err:
        print("error:", err); sys.exit(1)
    m = r["memory_server"]
    print(json.dumps(r, indent=2))
    print(f"memory requests = limits: {limit_for(m['recommended_bytes'])}Mi")
    print(f"startupProbe: periodSeconds 5, failureThreshold >= {math.ceil(m['recovery_seconds'] / 5)}")
    print(f"terminationGracePeriodSeconds >= {math.ceil(m['snapshot_seconds'])}")
    print(f"compose: start_period >= {math.ceil(m['recovery_seconds'])}s, "
          f"stop_grace_period >= {math.ceil(m['snapshot_seconds'])}s")
    sys.exit(0)

# --- render ---------------------------------------------------------------------------------------

base = render("deploy/k8s/base")
overlay = render("deploy/k8s/overlays/cluster")
compose = yaml.safe_load(open(ROOT / "deploy/docker-compose.yml"))
svc = compose["services"]
JOB_PATH = ROOT / "deploy/k8s/jobs/memory-reset.yaml"
jobs = [d for d in yaml.safe_load_all(open(JOB_PATH)) if d]
# The workspace's version (tomllib needs Python 3.11; the line itself is plain).
_ws = re.search(r"^\[workspace\.package\]\s*\n(?:[^\[].*\n)*?version\s*=\s*\"([^\"]+)\"",
                (ROOT / "Cargo.toml").read_text(), re.M)
VERSION = _ws[1] if _ws else None
NS = next((d["metadata"]["name"] for d in overlay if d["kind"] == "Namespace"), None)

# --- the compose file and the base agree (images, commands, ports, probes) -----------------------

containers, pods = {}, {}
for d in base:
    if d["kind"] in ("Deployment", "StatefulSet"):
        pods[d["metadata"]["name"]] = d
        for c in d["spec"]["template"]["spec"]["containers"]:
            containers[(d["metadata"]["name"], c["name"])] = c
want = {("hec-memory", "memory"): "memory", ("hec-memory", "actor-shm"): "actor-shm",
        ("hec-learner", "learner"): "learner", ("hec-actor-grpc", "actor"): "actor-grpc"}
compose_image = svc["memory"]["image"].split(":-", 1)[-1].rstrip("}")

def health_probe(c, probe, listen):
    """The problem with a probe of a TLS server, or None: an exec of `hec health` against
    https://127.0.0.1:<listen> with the CA and a name of the certificate."""
    p = c.get(probe)
    if p is None:
        return f"no {probe}"
    if any(k in p for k in ("grpc", "tcpSocket", "httpGet")):
        return f"{probe} is not an exec probe (the kubelet's probes cannot speak TLS)"
    cmd = p.get("exec", {}).get("command", [])
    if cmd[:2] != ["/usr/local/bin/hec", "health"]:
        return f"{probe} runs {cmd[:2]}, not `/usr/local/bin/hec health`"
    u = url(flag(cmd, "--addr"))
    if not u or u[0] != "https" or u[1] != "127.0.0.1" or u[2] != listen:
        return f"{probe} asks {flag(cmd, '--addr')}, not https://127.0.0.1:{listen}"
    if flag(cmd, "--tls-ca") is None or flag(cmd, "--tls-domain") is None:
        return f"{probe} lacks --tls-ca or --tls-domain"
    return None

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
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            problem = health_probe(c, probe, listen)
            if problem:
                errors.append(f"{key}: {problem}")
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
    pod_ports = {p["containerPort"] for cc in pods[name]["spec"]["template"]["spec"]["containers"]
                 for p in cc.get("ports", [])}
    for a in c["args"]:
        u = url(a)
        if not u:
            if a.startswith(("http:", "https:")):
                errors.append(f"{name}/{cname}: address {a} is not scheme://host:port")
            continue
        scheme, h, p = u
        if scheme != "https":
            errors.append(f"{name}/{cname} calls {a} without TLS (https://)")
        if h in ("127.0.0.1", "localhost"):
            if p not in pod_ports:
                errors.append(f"{name}/{cname} calls {a}, which no container of its pod serves")
        elif p not in services.get(h, set()):
            errors.append(f"{name}/{cname} calls {a}, which no Service serves")
if not any(d["kind"] == "Namespace" for d in overlay):
    errors.append("the overlay sets no namespace")

# --- one hec.toml ----------------------------------------------------------------------------------

kust = yaml.safe_load(open(ROOT / "deploy/k8s/base/kustomization.yaml"))
config_files = [ROOT / "deploy/k8s/base" / f for g in kust.get("configMapGenerator", [])
                if g["name"] == "hec-config" for f in g.get("files", [])]
if (ROOT / "deploy/hec.toml").exists():
    errors.append("deploy/hec.toml exists: the one hec.toml is deploy/k8s/base/hec.toml")
for name, s in svc.items():
    srcs = [v.rsplit(":", 2)[0] if v.endswith((":ro", ":rw")) else v.rsplit(":", 1)[0]
            for v in s.get("volumes", []) if isinstance(v, str) and ":/etc/hec/hec.toml" in v]
    if len(srcs) != 1:
        errors.append(f"compose {name}: mounts /etc/hec/hec.toml {len(srcs)} times"); continue
    m = re.fullmatch(r"\$\{HEC_CONFIG:-([^}]+)\}", srcs[0])
    if not m:
        errors.append(f"compose {name}: /etc/hec/hec.toml from {srcs[0]}, not ${{HEC_CONFIG:-…}}"); continue
    if (ROOT / "deploy" / m[1]).resolve() not in [f.resolve() for f in config_files]:
        errors.append(f"compose {name}: mounts {m[1]}, not the ConfigMap's file "
                      f"{[str(f.relative_to(ROOT)) for f in config_files]}")
cm = next((d for d in base if d["kind"] == "ConfigMap" and d["metadata"]["name"].startswith("hec-config")), None)
if cm is None or config_files and cm["data"].get("hec.toml") != config_files[0].read_text():
    errors.append("the rendered ConfigMap hec-config does not hold deploy/k8s/base/hec.toml")

# --- the memory and the learner: one StatefulSet each, headless Service, volume claims ------------

for sts_name, dir_flag in (("hec-memory", "--data-dir"), ("hec-learner", "--checkpoint-dir")):
    sts = find(base, "StatefulSet", sts_name)
    if sts is None:
        errors.append(f"{sts_name} is not a StatefulSet"); continue
    if find(base, "Deployment", sts_name):
        errors.append(f"{sts_name} is also a Deployment")
    for which, docs in (("base", base), ("overlay", overlay)):
        d = find(docs, "StatefulSet", sts_name)
        if d and d["spec"].get("replicas", 1) != 1:
            errors.append(f"{which}: {sts_name} has {d['spec'].get('replicas')} replicas; one until the memory is sharded")
    tmpl = sts["spec"]["template"]
    labels = tmpl["metadata"].get("labels", {})
    if not matches(sts["spec"]["selector"], labels):
        errors.append(f"{sts_name}: its selector does not match its pods")
    head = find(base, "Service", sts["spec"].get("serviceName", ""))
    if head is None:
        errors.append(f"{sts_name}: serviceName {sts['spec'].get('serviceName')} names no Service")
    else:
        if head["spec"].get("clusterIP") != "None":
            errors.append(f"{sts_name}: its serviceName {head['metadata']['name']} is not headless (clusterIP: None)")
        if head["spec"].get("publishNotReadyAddresses") is not True:
            errors.append(f"{sts_name}: {head['metadata']['name']} does not publish not-ready addresses")
        if not matches({"matchLabels": head["spec"].get("selector", {})}, labels):
            errors.append(f"{sts_name}: {head['metadata']['name']} does not select its pods")
    client = find(base, "Service", sts_name)
    if client is None or client["spec"].get("clusterIP") == "None":
        errors.append(f"{sts_name}: no ClusterIP Service {sts_name} for clients")
    elif not matches({"matchLabels": client["spec"].get("selector", {})}, labels):
        errors.append(f"{sts_name}: Service {sts_name} does not select its pods")
    ps = tmpl["spec"]
    c = ps["containers"][0]
    path = flag(c["args"], dir_flag)
    vcts = {v["metadata"]["name"] for v in sts["spec"].get("volumeClaimTemplates", [])}
    vol_names = {v["name"] for v in ps.get("volumes", [])}
    m = max((m for m in c.get("volumeMounts", []) if path and path.startswith(m["mountPath"].rstrip("/") + "/")),
            key=lambda m: len(m["mountPath"]), default=None)
    if m is None or m["name"] not in vcts or m["name"] in vol_names:
        errors.append(f"{sts_name}: {dir_flag} {path} is not on a volumeClaimTemplate")
    if ps.get("securityContext", {}).get("fsGroup") != 10001:
        errors.append(f"{sts_name}: pod securityContext fsGroup is not 10001 (the volume would not be writable)")

# --- sizing: Guaranteed QoS always; the windows and the limit from hec config --resources ---------

memory_sts = find(base, "StatefulSet", "hec-memory")
mem_ps = memory_sts["spec"]["template"]["spec"] if memory_sts else {"containers": []}
mem_c = next((c for c in mem_ps["containers"] if c["name"] == "memory"), None)
for c in mem_ps["containers"]:
    r = c.get("resources", {})
    for res in ("cpu", "memory"):
        req, lim = r.get("requests", {}).get(res), r.get("limits", {}).get(res)
        if req is None or lim is None or quantity(req) != quantity(lim):
            errors.append(f"hec-memory/{c['name']}: {res} requests {req} != limits {lim} (Guaranteed QoS needs them equal)")
startup = (mem_c or {}).get("startupProbe", {})
window = startup.get("periodSeconds", 10) * startup.get("failureThreshold", 3)
grace = mem_ps.get("terminationGracePeriodSeconds", 30)
mem_limit = quantity((mem_c or {}).get("resources", {}).get("limits", {}).get("memory", 0))
hc = svc["memory"].get("healthcheck", {})
try:
    start_period = duration(hc.get("start_period", "0s"))
    stop_grace = duration(svc["memory"].get("stop_grace_period", "10s"))
except ValueError as e:
    errors.append(f"compose memory: {e}"); start_period = stop_grace = 0
if "terminationGracePeriodSeconds" not in mem_ps:
    errors.append("hec-memory: terminationGracePeriodSeconds is not set (the default 30 s is sized for nothing)")
for k, where in (("start_period", hc), ("stop_grace_period", svc["memory"])):
    if k not in where:
        errors.append(f"compose memory: {k} is not set")
res, err = hec_resources()
if err:
    errors.append(err + " (unchecked until it works: startupProbe, terminationGracePeriodSeconds "
                  "and the memory limit in memory.yaml; start_period and stop_grace_period in compose)")
else:
    m = res["memory_server"]
    if window < m["recovery_seconds"]:
        errors.append(f"hec-memory: startupProbe allows {window} s, recovery may take {m['recovery_seconds']} s")
    if grace < m["snapshot_seconds"]:
        errors.append(f"hec-memory: terminationGracePeriodSeconds {grace} < snapshot_seconds {m['snapshot_seconds']}")
    rec = m["recommended_bytes"]
    if not rec <= mem_limit <= 2 * rec:
        errors.append(f"hec-memory/memory: memory limit {mem_limit / 2**20:.0f}Mi outside "
                      f"[recommended_bytes, 2 × recommended_bytes] = [{rec / 2**20:.0f}Mi, {2 * rec / 2**20:.0f}Mi]; "
                      f"the formula gives {limit_for(rec)}Mi")
    if start_period < m["recovery_seconds"]:
        errors.append(f"compose memory: healthcheck start_period {start_period} s < recovery_seconds {m['recovery_seconds']}")
    if stop_grace < m["snapshot_seconds"]:
        errors.append(f"compose memory: stop_grace_period {stop_grace} s < snapshot_seconds {m['snapshot_seconds']}")

# --- probes: liveness (and readiness) only after the startup probe --------------------------------

for (name, cname), c in containers.items():
    if "livenessProbe" in c and "startupProbe" not in c:
        errors.append(f"{name}/{cname}: a livenessProbe without a startupProbe (it would kill a recovering server)")
    if c.get("livenessProbe", {}).get("initialDelaySeconds"):
        errors.append(f"{name}/{cname}: livenessProbe initialDelaySeconds: the startupProbe gates it already")
if mem_c is not None and "startupProbe" not in mem_c:
    errors.append("hec-memory/memory: no startupProbe sized for recovery")

# --- shared memory clients, actors' metrics and ids ------------------------------------------------

if mem_c is not None:
    shm_envs = sum(int(flag(c["args"], "--envs") or 1) for c in mem_ps["containers"]
                   if c["args"][0] == "actor" and flag(c["args"], "--transport") == "shm")
    n = flag(mem_c["args"], "--shm-clients")
    if "--shm" in mem_c["args"] and (n is None or int(n) < shm_envs):
        errors.append(f"hec-memory: --shm-clients {n} < {shm_envs}, the shm sidecars' --envs summed")
cshm = svc["memory"]["command"]
shm_actor_envs = int(flag(svc["actor-shm"]["command"], "--envs") or 1)
for name in ("memory", "learner"):
    cmd = svc[name]["command"]
    if "--shm" in cmd and int(flag(cmd, "--shm-clients") or 0) < shm_actor_envs:
        errors.append(f"compose {name}: --shm needs --shm-clients >= actor-shm's --envs {shm_actor_envs}")
# The Python actors (image hec-gym) serve no metrics and take host:port addresses; they read
# the ConfigMap's hec.toml as written (--resolve) and run the compose gym profile's command.
GYM_ACTORS = {"hec-actor-gym"}
for name in GYM_ACTORS:
    c = containers.get((name, "actor"))
    if c is None:
        errors.append(f"no container ({name}, actor) in the base"); continue
    a, cg = c["args"], svc["actor-gym"]["command"]
    gym_image = svc["actor-gym"]["image"].split(":-", 1)[-1].rstrip("}")
    if c["image"] != gym_image:
        errors.append(f"{name}: image {c['image']}, compose actor-gym uses {gym_image}")
    mem_port, par_port = port(flag(mem_c["args"], "--listen")) if mem_c else None, None
    lc = containers.get(("hec-learner", "learner"))
    par_port = port(flag(lc["args"], "--listen")) if lc else None
    if flag(a, "--memory") != f"hec-memory:{mem_port}" or flag(a, "--params") != f"hec-learner:{par_port}":
        errors.append(f"{name}: --memory {flag(a, '--memory')} --params {flag(a, '--params')}, "
                      f"not hec-memory:{mem_port} hec-learner:{par_port}")
    if "--resolve" not in a or flag(a, "--config") != "/etc/hec/hec.toml":
        errors.append(f"{name}: reads /etc/hec/hec.toml as written only with --resolve")
    if flag(a, "--env") != "$(HEC_GYM_ENV)" or not (flag(cg, "--env") or "").endswith("CartPole-v1}") \
            or env_of(c).get("HEC_GYM_ENV") != "CartPole-v1":
        errors.append(f"{name}: HEC_GYM_ENV {env_of(c).get('HEC_GYM_ENV')} / --env {flag(a, '--env')} "
                      f"differ from compose actor-gym's {flag(cg, '--env')}")
    for f in ("--episodes", "--wait-params-s"):
        if flag(a, f) != flag(cg, f):
            errors.append(f"{name}: {f} {flag(a, f)} but compose actor-gym {flag(cg, f)}")
for (name, cname), c in containers.items():
    a = c["args"]
    if a[0] != "actor" or name in GYM_ACTORS:
        continue
    if flag(a, "--metrics") != "0.0.0.0:9103":
        errors.append(f"{name}/{cname}: --metrics {flag(a, '--metrics')}, not 0.0.0.0:9103")
    ports_ = {p["containerPort"]: p.get("name") for p in c.get("ports", [])}
    if 9103 not in ports_ or not (ports_[9103] or "").endswith("metrics"):
        errors.append(f"{name}/{cname}: no containerPort 9103 named …metrics")
    if name == "hec-actor-grpc" and ports_.get(9103) != "metrics":
        errors.append(f"{name}/{cname}: its port 9103 is not named metrics")
    u = url(flag(a, "--memory"))
    if u is None:
        errors.append(f"{name}/{cname}: no --memory (actor ids come from the memory over gRPC)")
    elif flag(a, "--transport") == "shm" and (u[1] != "127.0.0.1" or u[2] != port(flag(mem_c["args"], "--listen"))):
        errors.append(f"{name}/{cname}: a sidecar's --memory must be the memory in its pod, not {flag(a, '--memory')}")
for name in ("actor-shm", "actor-grpc"):
    cmd = svc[name]["command"]
    if flag(cmd, "--metrics") != "0.0.0.0:9103":
        errors.append(f"compose {name}: --metrics {flag(cmd, '--metrics')}, not 0.0.0.0:9103")
    u = url(flag(cmd, "--memory"))
    if u is None or u[1] != "memory" or u[2] != port(flag(cshm, "--listen")):
        errors.append(f"compose {name}: --memory {flag(cmd, '--memory')}, not http://memory:{port(flag(cshm, '--listen'))}")
for name, d in pods.items():
    seen_ports, seen_names = {}, {}
    for c in d["spec"]["template"]["spec"]["containers"]:
        for p in c.get("ports", []):
            for table, k in ((seen_ports, p["containerPort"]), (seen_names, p.get("name"))):
                if k is not None and k in table:
                    errors.append(f"{name}: port {k} declared by both {table[k]} and {c['name']}")
                table[k] = c["name"]
        lp = [port(flag(c["args"], f)) for f in ("--listen", "--metrics") if flag(c["args"], f)]
        declared = {p["containerPort"] for p in c.get("ports", [])}
        for p in lp:
            if p not in declared:
                errors.append(f"{name}/{c['name']}: listens on {p} but does not declare it")
text = "\n".join(p.read_text() for p in [*(ROOT / "deploy/k8s").rglob("*.yaml"), ROOT / "deploy/docker-compose.yml"])
if re.search(r"draws? (its|their) own actor id|random(ly)? (drawn )?actor id|actor ids? (are |is )?drawn", text, re.I):
    errors.append("a manifest still says actor ids are drawn at random (the memory hands them out)")

# --- tokens and TLS ----------------------------------------------------------------------------------

cert = find(overlay, "Certificate", "hec-tls")
dns = set(cert["spec"].get("dnsNames", [])) if cert else set()
if cert is None:
    errors.append("the overlay has no cert-manager Certificate hec-tls")
else:
    if cert["spec"].get("secretName") != "hec-tls":
        errors.append(f"Certificate hec-tls writes Secret {cert['spec'].get('secretName')}, not hec-tls")
    if not cert["spec"].get("issuerRef", {}).get("name"):
        errors.append("Certificate hec-tls has no issuerRef")
    for sts_name in ("hec-memory", "hec-learner"):
        sts = find(overlay, "StatefulSet", sts_name)
        h = sts["spec"]["serviceName"] if sts else f"{sts_name}-headless"
        for n in (sts_name, f"{sts_name}.{NS}.svc", f"{sts_name}.{NS}.svc.cluster.local",
                  f"{sts_name}-0.{h}", f"{sts_name}-0.{h}.{NS}.svc", f"{sts_name}-0.{h}.{NS}.svc.cluster.local"):
            if n not in dns:
                errors.append(f"Certificate hec-tls lacks the name {n}")
for d in base + overlay:
    if d["kind"] == "Secret":
        errors.append(f"Secret {d['metadata']['name']} is rendered: Secrets are created by the user (docs/deploy.md)")
for kf in (ROOT / "deploy/k8s").rglob("kustomization.yaml"):
    k = yaml.safe_load(open(kf))
    if "secretGenerator" in k or "patches" in k:
        errors.append(f"{kf.relative_to(ROOT)}: secretGenerator/patches are not used here")

def want_secret(where, ps, c, var, secret, key):
    path = env_of(c).get(var)
    if path is None:
        errors.append(f"{where}: no {var}"); return
    vol, k = file_source(ps, c, path)
    if secret_of(vol) != secret or k != key:
        errors.append(f"{where}: {var}={path} is not key {key} of Secret {secret} ({secret_of(vol)}, {k})")

for (name, cname), c in containers.items():
    ps = pods[name]["spec"]["template"]["spec"]
    where, a = f"{name}/{cname}", c["args"]
    server = flag(a, "--listen") is not None
    client = a[0] in ("learner", "actor")
    want_secret(where, ps, c, "HEC_TOKEN_FILE", "hec-tokens", "write-token")
    if server:
        want_secret(where, ps, c, "HEC_READ_TOKEN_FILE", "hec-tokens", "read-token")
        want_secret(where, ps, c, "HEC_TLS_CERT", "hec-tls", "tls.crt")
        want_secret(where, ps, c, "HEC_TLS_KEY", "hec-tls", "tls.key")
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            cmd = c.get(probe, {}).get("exec", {}).get("command", [])
            ca, dom = flag(cmd, "--tls-ca"), flag(cmd, "--tls-domain")
            if ca:
                vol, k = file_source(ps, c, ca)
                if secret_of(vol) != "hec-tls" or k != "ca.crt":
                    errors.append(f"{where}: {probe} --tls-ca {ca} is not ca.crt of Secret hec-tls")
            if dns and dom and dom not in dns:
                errors.append(f"{where}: {probe} --tls-domain {dom} is not a name of the certificate")
    else:
        # Least privilege: a pure client reads neither the key nor the read-only token.
        for m in c.get("volumeMounts", []):
            vol = next((v for v in ps.get("volumes", []) if v["name"] == m["name"]), {})
            items = {i["key"] for i in vol.get("secret", {}).get("items", [])} if "secret" in vol else set()
            if "secret" in vol and ("items" not in vol["secret"] or items & {"tls.key", "read-token"}):
                errors.append(f"{where}: mounts more of Secret {secret_of(vol)} than a client needs")
    if client:
        want_secret(where, ps, c, "HEC_TLS_CA", "hec-tls", "ca.crt")
        domain = env_of(c).get("HEC_TLS_DOMAIN")
        for f in ("--memory", "--params"):
            u = url(flag(a, f))
            if u and dns and (domain or u[1]) not in dns:
                errors.append(f"{where}: {f} {flag(a, f)} is checked against the name "
                              f"{domain or u[1]}, which the certificate lacks")
    for m in c.get("volumeMounts", []):
        vol = next((v for v in ps.get("volumes", []) if v["name"] == m["name"]), {})
        if ("secret" in vol or "configMap" in vol) and m.get("readOnly") is not True:
            errors.append(f"{where}: {m['mountPath']} (a Secret or ConfigMap) is not mounted readOnly")

# --- Pod Security "restricted" ---------------------------------------------------------------------

RESTRICTED_VOLUMES = {"configMap", "csi", "downwardAPI", "emptyDir", "ephemeral",
                      "persistentVolumeClaim", "projected", "secret"}
for d in base + overlay + jobs:
    if d["kind"] not in WORKLOADS:
        continue
    where = f"{d['kind']} {d['metadata']['name']}"
    ps = d["spec"]["template"]["spec"]
    psc = ps.get("securityContext", {})
    if ps.get("automountServiceAccountToken") is not False:
        errors.append(f"{where}: automountServiceAccountToken is not false")
    if psc.get("seccompProfile", {}).get("type") != "RuntimeDefault":
        errors.append(f"{where}: pod seccompProfile is not RuntimeDefault")
    for k in ("hostNetwork", "hostPID", "hostIPC"):
        if ps.get(k):
            errors.append(f"{where}: {k}")
    vols = {v["name"]: v for v in ps.get("volumes", [])}
    vcts = {v["metadata"]["name"] for v in d["spec"].get("volumeClaimTemplates", [])}
    for v in vols.values():
        kinds = set(v) - {"name"}
        if not kinds <= RESTRICTED_VOLUMES:
            errors.append(f"{where}: volume {v['name']} of a type restricted forbids: {sorted(kinds)}")
    for c in containers_of(ps):
        w = f"{where}/{c['name']}"
        sc = c.get("securityContext", {})
        if sc.get("allowPrivilegeEscalation") is not False:
            errors.append(f"{w}: allowPrivilegeEscalation is not false")
        if sc.get("capabilities", {}).get("drop") != ["ALL"] or sc.get("capabilities", {}).get("add"):
            errors.append(f"{w}: capabilities are not {{drop: [ALL]}}")
        if sc.get("readOnlyRootFilesystem") is not True:
            errors.append(f"{w}: readOnlyRootFilesystem is not true")
        if sc.get("privileged"):
            errors.append(f"{w}: privileged")
        if sc.get("runAsNonRoot", psc.get("runAsNonRoot")) is not True:
            errors.append(f"{w}: runAsNonRoot is not true")
        if sc.get("runAsUser", psc.get("runAsUser", 0)) == 0:
            errors.append(f"{w}: runs as uid 0 (or as the image says)")
        tmp = next((m for m in c.get("volumeMounts", []) if m["mountPath"] == "/tmp"), None)
        if tmp is None or "emptyDir" not in vols.get(tmp["name"], {}):
            errors.append(f"{w}: no emptyDir at /tmp (the root file system is read-only)")
        for m in c.get("volumeMounts", []):
            v = vols.get(m["name"])
            writable = m["name"] in vcts or (v is not None and ("emptyDir" in v or "persistentVolumeClaim" in v))
            if not m.get("readOnly") and not writable:
                errors.append(f"{w}: {m['mountPath']} is writable but not an emptyDir or a claim")
ns_doc = find(overlay, "Namespace", NS or "")
for mode in ("enforce", "audit", "warn"):
    if (ns_doc or {}).get("metadata", {}).get("labels", {}).get(f"pod-security.kubernetes.io/{mode}") != "restricted":
        errors.append(f"Namespace {NS}: pod-security.kubernetes.io/{mode} is not restricted")

# --- labels and annotations ------------------------------------------------------------------------

COMPONENT = {"hec-memory": "memory", "hec-learner": "learner", "hec-actor-grpc": "actor",
             "hec-actor-gym": "actor"}
for name, d in pods.items():
    t = d["spec"]["template"]["metadata"]
    lab, ann = t.get("labels", {}), t.get("annotations", {})
    expect = {"app.kubernetes.io/name": name, "app.kubernetes.io/component": COMPONENT.get(name),
              "app.kubernetes.io/part-of": "hec", "app.kubernetes.io/version": VERSION}
    for k, v in expect.items():
        if lab.get(k) != v:
            errors.append(f"{name}: pod label {k}={lab.get(k)}, want {v}")
    metrics_ports = {str(p["containerPort"]) for c in d["spec"]["template"]["spec"]["containers"]
                     for p in c.get("ports", []) if p.get("name") == "metrics"}
    if name in GYM_ACTORS and not metrics_ports and not ann:
        continue  # nothing to scrape
    if ann.get("prometheus.io/scrape") != "true" or ann.get("prometheus.io/path") != "/metrics" \
            or ann.get("prometheus.io/port") not in metrics_ports:
        errors.append(f"{name}: prometheus.io annotations {ann} do not name its metrics port {sorted(metrics_ports)}")

# --- NetworkPolicy: who reaches what ------------------------------------------------------------

policies = [d for d in overlay if d["kind"] == "NetworkPolicy"]
o_pods = {d["metadata"]["name"]: d for d in overlay if d["kind"] in ("Deployment", "StatefulSet")}
pod_labels = {n: d["spec"]["template"]["metadata"].get("labels", {}) for n, d in o_pods.items()}
HERE = {"kubernetes.io/metadata.name": NS or "default"}

def allowed(src, src_ns, dst, p):
    """Whether a pod with labels src in a namespace with labels src_ns may open port p of
    the pod dst, by NetworkPolicy's rules (ingress; ipBlock peers ignored)."""
    dst_ports = {pp.get("name"): pp["containerPort"] for c in o_pods[dst]["spec"]["template"]["spec"]["containers"]
                 for pp in c.get("ports", [])}
    sel = [q for q in policies if matches(q["spec"]["podSelector"], pod_labels[dst])
           and "Ingress" in q["spec"].get("policyTypes", ["Ingress"])]
    if not sel:
        return True
    for q in sel:
        for rule in q["spec"].get("ingress", []):
            ports_ok = "ports" not in rule or any(
                (dst_ports.get(r["port"]) if isinstance(r["port"], str) else r["port"]) == p for r in rule["ports"])
            peers = rule.get("from")
            peer_ok = not peers or any(
                ("podSelector" in f or "namespaceSelector" in f)
                and matches(f.get("namespaceSelector", {"matchLabels": HERE}) if "namespaceSelector" in f else {"matchLabels": HERE}, src_ns)
                and ("podSelector" not in f or matches(f["podSelector"], src))
                for f in peers)
            if ports_ok and peer_ok:
                return True
    return False

if not policies:
    errors.append("no NetworkPolicy in the overlay")
elif all(n in pod_labels for n in ("hec-memory", "hec-learner", "hec-actor-grpc")):
    for n, lab in pod_labels.items():
        if not any(matches(q["spec"]["podSelector"], lab) and not q["spec"].get("ingress")
                   and "Ingress" in q["spec"].get("policyTypes", []) for q in policies):
            errors.append(f"{n}: no default-deny ingress policy selects its pods")
    reader, stranger = {"hec.io/memory-client": "true"}, {"app": "someone-else"}
    monitoring = {"kubernetes.io/metadata.name": "monitoring"}
    actor, learner, memory = pod_labels["hec-actor-grpc"], pod_labels["hec-learner"], pod_labels["hec-memory"]
    cases = [  # (who, labels, namespace labels, to, port, allowed?)
        ("a gRPC actor", actor, HERE, "hec-memory", 50051, True),
        ("the learner", learner, HERE, "hec-memory", 50051, True),
        ("a reader (hec.io/memory-client)", reader, HERE, "hec-memory", 50051, True),
        ("another pod of the namespace", stranger, HERE, "hec-memory", 50051, False),
        ("a pod of the monitoring namespace", {}, monitoring, "hec-memory", 50051, False),
        ("an actor-labelled pod of another namespace", actor, {"kubernetes.io/metadata.name": "elsewhere"}, "hec-memory", 50051, False),
        ("a gRPC actor", actor, HERE, "hec-learner", 50052, True),
        ("the memory's pod (its shm actors)", memory, HERE, "hec-learner", 50052, True),
        ("a reader (hec.io/memory-client)", reader, HERE, "hec-learner", 50052, False),
        ("another pod of the namespace", stranger, HERE, "hec-learner", 50052, False),
        ("another pod of the namespace", stranger, HERE, "hec-actor-grpc", 50051, False),
    ]
    for dst, p in (("hec-memory", 9101), ("hec-memory", 9103), ("hec-learner", 9102), ("hec-actor-grpc", 9103)):
        cases += [("another pod of the namespace", stranger, HERE, dst, p, True),
                  ("a pod of the monitoring namespace", {}, monitoring, dst, p, True)]
    for who, lab, ns, dst, p, ok in cases:
        if allowed(lab, ns, dst, p) != ok:
            errors.append(f"NetworkPolicy: {who} {'cannot' if ok else 'can'} reach {dst}:{p}")

# --- operations: disruption budget, spreading, anti-affinity, monitoring ------------------------

actor_d = find(base, "Deployment", "hec-actor-grpc")
if actor_d:
    alab = actor_d["spec"]["template"]["metadata"]["labels"]
    if not any(d["kind"] == "PodDisruptionBudget" and matches(d["spec"].get("selector"), alab)
               and ("maxUnavailable" in d["spec"] or "minAvailable" in d["spec"]) for d in base):
        errors.append("no PodDisruptionBudget selects the gRPC actors")
    tsc = actor_d["spec"]["template"]["spec"].get("topologySpreadConstraints", [])
    if not any(t.get("topologyKey") == "kubernetes.io/hostname" and t.get("whenUnsatisfiable") == "ScheduleAnyway"
               and matches(t.get("labelSelector"), alab) for t in tsc):
        errors.append("hec-actor-grpc: no topologySpreadConstraint over kubernetes.io/hostname (ScheduleAnyway) on its own pods")
for a, b in (("hec-memory", "hec-learner"), ("hec-learner", "hec-memory")):
    if a in pods and b in pods:
        terms = pods[a]["spec"]["template"]["spec"].get("affinity", {}).get("podAntiAffinity", {}) \
            .get("preferredDuringSchedulingIgnoredDuringExecution", [])
        blab = pods[b]["spec"]["template"]["metadata"]["labels"]
        if not any(t["podAffinityTerm"].get("topologyKey") == "kubernetes.io/hostname"
                   and matches(t["podAffinityTerm"].get("labelSelector"), blab) for t in terms):
            errors.append(f"{a}: no preferred podAntiAffinity to {b} across nodes")
smon = [d for d in overlay if d["kind"] == "ServiceMonitor" and d["apiVersion"] == "monitoring.coreos.com/v1"]
o_services = {d["metadata"]["name"]: d for d in overlay if d["kind"] == "Service"}
for s in ("hec-memory", "hec-learner"):
    sd = o_services.get(s)
    names = {p.get("name") for p in (sd or {}).get("spec", {}).get("ports", [])}
    if not any(matches(m["spec"].get("selector"), (sd or {}).get("metadata", {}).get("labels", {}))
               and "metrics" in {e.get("port") for e in m["spec"].get("endpoints", [])} & names for m in smon):
        errors.append(f"no ServiceMonitor scrapes the metrics port of Service {s}")
for m in smon:
    for e in m["spec"].get("endpoints", []):
        if not any(matches(m["spec"].get("selector"), sd["metadata"].get("labels", {}))
                   and e.get("port") in {p.get("name") for p in sd["spec"]["ports"]} for sd in o_services.values()):
            errors.append(f"ServiceMonitor {m['metadata']['name']}: endpoint port {e.get('port')} is on no Service it selects")
for m in (d for d in overlay if d["kind"] == "PodMonitor"):
    for n, lab in pod_labels.items():
        if matches(m["spec"].get("selector"), lab):
            pnames = {p.get("name") for c in o_pods[n]["spec"]["template"]["spec"]["containers"] for p in c.get("ports", [])}
            for e in m["spec"].get("podMetricsEndpoints", []):
                if e.get("port") not in pnames:
                    errors.append(f"PodMonitor {m['metadata']['name']}: {n} has no port {e.get('port')}")
rules = [r for d in overlay if d["kind"] == "PrometheusRule" for g in d["spec"].get("groups", [])
         for r in g.get("rules", []) if "alert" in r]
exprs = [re.sub(r"\s+", " ", str(r["expr"])) for r in rules]
def some(pattern):
    return any(re.search(pattern, e) for e in exprs)
for what, pattern in (("hec_memory_write_failed == 1", r"hec_memory_write_failed\b.*==\s*1"),
                      ("increases of hec_actor_chunks_dropped_total", r"(increase|rate)\(\s*hec_actor_chunks_dropped_total"),
                      ("increases of hec_actor_chunks_rejected_total", r"(increase|rate)\(\s*hec_actor_chunks_rejected_total"),
                      ("increases of hec_memory_shm_rejected_total", r"(increase|rate)\(\s*hec_memory_shm_rejected_total"),
                      ("the memory being down", r"\bup\{[^}]*job=\"hec-memory\"")):
    if not some(pattern):
        errors.append(f"PrometheusRule: no alert on {what}")
exported = set()
for f in (ROOT / "src").rglob("*.rs"):
    exported |= set(re.findall(r"\"(hec_[a-z0-9_]+)\"", f.read_text()))
for e in exprs:
    for metric in set(re.findall(r"\b(hec_[a-z0-9_]+)\b", e)) - exported:
        errors.append(f"PrometheusRule: {metric} is not a metric hec exports (src/)")

# --- the shape-change Job ------------------------------------------------------------------------

job = next((d for d in jobs if d["kind"] == "Job"), None)
if any(d["kind"] == "Job" for d in base + overlay):
    errors.append("a Job is rendered by a kustomization: deploy/k8s/jobs/ is applied by hand")
if job is None:
    errors.append(f"{JOB_PATH.relative_to(ROOT)}: no Job")
elif memory_sts and mem_c:
    jps = job["spec"]["template"]["spec"]
    jc = jps["containers"][0]
    cmd = jc.get("command", []) + jc.get("args", [])
    if cmd[:2] != ["/usr/local/bin/hec", "memory-reset"]:
        errors.append(f"Job {job['metadata']['name']}: runs {cmd[:2]}, not /usr/local/bin/hec memory-reset")
    if flag(cmd, "--data-dir") != flag(mem_c["args"], "--data-dir"):
        errors.append(f"Job {job['metadata']['name']}: --data-dir {flag(cmd, '--data-dir')}, the memory's is "
                      f"{flag(mem_c['args'], '--data-dir')}")
    vct = next((m["name"] for m in mem_c.get("volumeMounts", []) if m["mountPath"] == "/data"), None)
    claim = f"{vct}-{memory_sts['metadata']['name']}-0"
    jm = next((m for m in jc.get("volumeMounts", []) if m["mountPath"] == "/data"), None)
    jv = next((v for v in jps.get("volumes", []) if jm and v["name"] == jm["name"]), {})
    if jv.get("persistentVolumeClaim", {}).get("claimName") != claim:
        errors.append(f"Job {job['metadata']['name']}: /data is not the memory's claim {claim}")
    o_mem = find(overlay, "StatefulSet", "hec-memory")
    o_image = next(c["image"] for c in o_mem["spec"]["template"]["spec"]["containers"]) if o_mem else None
    if jc["image"] != o_image:
        errors.append(f"Job {job['metadata']['name']}: image {jc['image']}, the overlay's is {o_image}")
    if jps.get("restartPolicy") != "Never":
        errors.append(f"Job {job['metadata']['name']}: restartPolicy is not Never")

for e in errors:
    print("error:", e)
print(f"{len(base)} base manifests, {len(overlay)} overlay manifests, {len(errors)} disagreements")
sys.exit(1 if errors else 0)
