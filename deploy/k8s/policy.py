#!/usr/bin/env python3
"""Policy checks of spac's rendered Kubernetes manifests, and of the role configs' field names.

  policy.py manifests RENDERED.yaml --overlay dev|prod
  policy.py configs REPO_ROOT
  policy.py dashboard REPO_ROOT     (deploy/grafana/spac.json, deploy/prometheus/prometheus.yml)

Prints every check; exits 1 if any fails. Needs PyYAML (manifests) and Python >= 3.11 (configs).
"""

import re
import sys
from pathlib import Path

failures = []


def check(ok, what):
    print(("  ok    " if ok else "  FAIL  ") + what)
    if not ok:
        failures.append(what)
    return ok


# ---------------------------------------------------------------------------------------------
# manifests


def containers(pod):
    return [("init", c) for c in pod.get("initContainers", [])] + [
        ("", c) for c in pod.get("containers", [])
    ]


def probe_ports_numeric(probe):
    for kind in ("grpc", "httpGet", "tcpSocket"):
        if kind in probe:
            return isinstance(probe[kind].get("port"), int)
    return "exec" in probe


HEALTH_PORT, METRICS_PORT = 8081, 9090
SCRAPE = {"prometheus.io/scrape": "true", "prometheus.io/port": str(METRICS_PORT), "prometheus.io/path": "/metrics"}


def env_of(c):
    return {e["name"]: e for e in c.get("env", [])}


def check_workload(obj, overlay):
    kind, name = obj["kind"], obj["metadata"]["name"]
    pod = obj["spec"]["template"]["spec"]
    psc = pod.get("securityContext", {})
    ann = obj["spec"]["template"]["metadata"].get("annotations", {})
    check(all(ann.get(k) == v for k, v in SCRAPE.items()),
          f"{kind}/{name}: pod template annotations " + ", ".join(f"{k}: {v}" for k, v in SCRAPE.items()))
    check(psc.get("seccompProfile", {}).get("type") == "RuntimeDefault"
          or all(c.get("securityContext", {}).get("seccompProfile", {}).get("type") == "RuntimeDefault"
                 for _, c in containers(pod)),
          f"{kind}/{name}: seccompProfile RuntimeDefault")
    check(pod.get("automountServiceAccountToken") is False,
          f"{kind}/{name}: automountServiceAccountToken false (spac never calls the API server)")
    for init, c in containers(pod):
        cid = f"{kind}/{name} {init}container {c['name']}"
        sc = c.get("securityContext", {})
        res = c.get("resources", {})
        for part in ("requests", "limits"):
            check(all(k in res.get(part, {}) for k in ("cpu", "memory")), f"{cid}: resources.{part} cpu+memory")
        check(sc.get("runAsNonRoot", psc.get("runAsNonRoot")) is True, f"{cid}: runAsNonRoot")
        uid = sc.get("runAsUser", psc.get("runAsUser"))
        check(isinstance(uid, int) and uid > 0, f"{cid}: numeric non-root runAsUser ({uid})")
        check(sc.get("readOnlyRootFilesystem") is True, f"{cid}: readOnlyRootFilesystem")
        check(sc.get("allowPrivilegeEscalation") is False, f"{cid}: allowPrivilegeEscalation false")
        check("ALL" in sc.get("capabilities", {}).get("drop", []), f"{cid}: capabilities drop ALL")
        image = c.get("image", "")
        check(":" in image.rsplit("/", 1)[-1] and not image.endswith(":latest"),
              f"{cid}: image has a tag and it is not latest ({image})")
        probes = {p: c[p] for p in ("livenessProbe", "readinessProbe", "startupProbe") if p in c}
        for p, spec in probes.items():
            check(probe_ports_numeric(spec), f"{cid}: {p} uses a numeric port")
        if init:
            continue
        if c["name"] == "env-server":
            # An outside environment's sidecar (components/env-sidecar): not spac, so no health
            # service or metrics of spac's; it serves the pod's loopback only and is probed there.
            args = c.get("args", [])
            check("--addr" in args and args[args.index("--addr") + 1].startswith("127.0.0.1:"),
                  f"{cid}: serves the pod's loopback only")
            check("livenessProbe" in probes and ("startupProbe" in probes or "readinessProbe" in probes),
                  f"{cid}: liveness and startup probes")
            check(not c.get("ports"), f"{cid}: no container port (nothing outside the pod reaches it)")
            continue
        ports = {p.get("name"): p.get("containerPort") for p in c.get("ports", [])}
        args, env = c.get("args", []), env_of(c)
        check("livenessProbe" in probes, f"{cid}: livenessProbe")
        check("readinessProbe" in probes or "startupProbe" in probes, f"{cid}: readiness or startup probe")
        check(all("grpc" in s and s["grpc"].get("port") == HEALTH_PORT for s in probes.values()),
              f"{cid}: probes are gRPC health probes on {HEALTH_PORT}")
        check(ports.get("health") == HEALTH_PORT and f"--health-addr=0.0.0.0:{HEALTH_PORT}" in args,
              f"{cid}: serves health on {HEALTH_PORT} (--health-addr, port named health)")
        check(ports.get("metrics") == METRICS_PORT
              and (f"--metrics-addr=0.0.0.0:{METRICS_PORT}" in args
                   or env.get("SPAC_METRICS_ADDR", {}).get("value") == f"0.0.0.0:{METRICS_PORT}"),
              f"{cid}: serves metrics on {METRICS_PORT} (--metrics-addr, port named metrics)")
        fmt = env.get("SPAC_LOG_FORMAT", {}).get("value")
        allowed = ("json",) if overlay == "prod" else ("json", "text")
        check(fmt in allowed, f"{cid}: SPAC_LOG_FORMAT={fmt} ({' or '.join(allowed)} in {overlay})")


def mounts_of(c):
    return {m["name"]: m["mountPath"] for m in c.get("volumeMounts", [])}


def secret_items(pod, container):
    mounted = mounts_of(container)
    keys = set()
    for v in pod.get("volumes", []):
        if v["name"] in mounted and "secret" in v and v["secret"]["secretName"].startswith("spac-tokens"):
            keys |= {i["key"] for i in v["secret"].get("items", [])} or {"<all keys>"}
    return keys


def rule_ports(rule):
    return {p.get("port") for p in rule.get("ports", [])}


def check_networkpolicy(role, np):
    rules = np["spec"].get("ingress", [])
    check("Ingress" in np["spec"].get("policyTypes", []), f"{role}: NetworkPolicy restricts ingress")
    check(all(rule.get("ports") for rule in rules), f"{role}: every ingress rule names its ports")
    mon = [r for r in rules if METRICS_PORT in rule_ports(r)]
    check(len(mon) == 1 and rule_ports(mon[0]) == {METRICS_PORT} and mon[0].get("from") == [
        {"namespaceSelector": {"matchLabels": {"kubernetes.io/metadata.name": "monitoring"}}}],
        f"{role}: metrics port {METRICS_PORT} open only to namespace monitoring")
    if role == "worker":
        opened = set().union(*map(rule_ports, rules)) if rules else set()
        check(opened == {HEALTH_PORT, METRICS_PORT},
              f"worker: ingress only to health {HEALTH_PORT} and metrics {METRICS_PORT} ({sorted(opened)})")


def check_manifests(path, overlay):
    import yaml

    docs = [d for d in yaml.safe_load_all(Path(path).read_text()) if d]
    print(f"policy: {len(docs)} objects in {path} ({overlay})")
    by = {(d["kind"], d["metadata"]["name"]): d for d in docs}

    for _, obj in sorted(by.items()):
        if obj["kind"] in ("StatefulSet", "Deployment", "DaemonSet", "Job"):
            check_workload(obj, overlay)

    for role, db_flag in (("league", "--db=/data/league.db"), ("learner", "--resume")):
        sts = by.get(("StatefulSet", f"spac-{role}"))
        if not check(sts is not None, f"{role}: is a StatefulSet"):
            continue
        check(sts["spec"].get("replicas") == 1, f"{role}: exactly 1 replica")
        vcts = [v["metadata"]["name"] for v in sts["spec"].get("volumeClaimTemplates", [])]
        c = sts["spec"]["template"]["spec"]["containers"][0]
        check(bool(vcts) and any(n in mounts_of(c) for n in vcts),
              f"{role}: a volumeClaimTemplates PVC is mounted ({vcts})")
        check(db_flag in c.get("args", []), f"{role}: runs with {db_flag}")
        check(any(a.startswith("--health-addr=") for a in c.get("args", [])), f"{role}: --health-addr")
        check(secret_items(sts["spec"]["template"]["spec"], c) == {"worker-token", "admin-token"},
              f"{role}: mounts the worker and the admin token")
        for a in ("--worker-token-file=", "--admin-token-file="):
            check(any(x.startswith(a) for x in c.get("args", [])), f"{role}: passes {a[:-1]}")
        svc = by.get(("Service", f"spac-{role}"))
        check(svc is not None, f"{role}: has a Service")

    lrn = by.get(("StatefulSet", "spac-learner"))
    if lrn:
        pod = lrn["spec"]["template"]["spec"]
        sp = pod["containers"][0].get("startupProbe", {})
        budget = sp.get("failureThreshold", 3) * sp.get("periodSeconds", 10)
        check(budget >= 300, f"learner: startupProbe allows {budget} s (>= 300 s to load a checkpoint)")
        check(pod.get("terminationGracePeriodSeconds", 30) >= 120,
              f"learner: terminationGracePeriodSeconds {pod.get('terminationGracePeriodSeconds')} >= 120")
        check(any(a.startswith("--checkpoint-dir=/data") for a in pod["containers"][0]["args"]),
              "learner: checkpoints on the PVC")
    svc = by.get(("Service", "spac-learner"))
    check(svc is not None and svc["spec"].get("clusterIP") == "None", "learner: headless Service")
    svc = by.get(("Service", "spac-league"))
    check(svc is not None and svc["spec"].get("type", "ClusterIP") == "ClusterIP"
          and svc["spec"].get("clusterIP") != "None", "league: ClusterIP Service")

    wk = by.get(("Deployment", "spac-worker"))
    if check(wk is not None, "worker: is a Deployment"):
        pod = wk["spec"]["template"]["spec"]
        check(not any("persistentVolumeClaim" in v for v in pod.get("volumes", [])), "worker: no PVC")
        check(secret_items(pod, pod["containers"][0]) == {"worker-token"}, "worker: mounts only the worker token")
        check(not any(a.startswith("--admin-token-file") for a in pod["containers"][0]["args"]),
              "worker: no admin token flag")
        wid = env_of(pod["containers"][0]).get("SPAC_WORKER_ID", {})
        check(wid.get("valueFrom", {}).get("fieldRef", {}).get("fieldPath") == "metadata.name",
              "worker: SPAC_WORKER_ID from the pod name (downward API)")
        check(not any(a.startswith(("--worker-id", "--seed")) for a in pod["containers"][0]["args"]),
              "worker: no --worker-id/--seed flag (one value would be shared by every replica)")
        want = 2 if overlay in ("dev", "mpe") else None
        n = wk["spec"].get("replicas")
        check(n == want if want else n > 2, f"worker: {n} replicas")
    hpa = by.get(("HorizontalPodAutoscaler", "spac-worker"))
    check(hpa is not None and hpa["apiVersion"] == "autoscaling/v2"
          and hpa["spec"]["scaleTargetRef"]["name"] == "spac-worker", "worker: autoscaling/v2 HPA")

    for role in ("league", "learner", "worker"):
        np = by.get(("NetworkPolicy", f"spac-{role}"))
        if check(np is not None, f"{role}: NetworkPolicy"):
            check_networkpolicy(role, np)
    secrets = [k[1] for k in by if k[0] == "Secret"]
    if overlay == "prod":
        check(not secrets, f"prod: no Secret in the manifests (pre-created): {secrets}")
    else:
        check(any(s.startswith("spac-tokens") for s in secrets), "dev: example token Secret generated")
    cms = [k[1] for k in by if k[0] == "ConfigMap" and k[1].startswith("spac-config")]
    if check(len(cms) == 1, "ConfigMap spac-config"):
        data = by[("ConfigMap", cms[0])]["data"]
        check(set(data) == {"league.toml", "learner.toml", "worker.toml"}, "ConfigMap: one TOML per role")


# ---------------------------------------------------------------------------------------------
# configs: every key must be a field of the Rust struct (serde deny_unknown_fields)

STRUCTS = {
    "LeagueConfig": "crates/spac-league/src/lib.rs",
    "LearnerConfig": "crates/spac-learner/src/config.rs",
    "WorkerConfig": "crates/spac-worker/src/config.rs",
    "NetConfig": "crates/spac-rpc/src/config.rs",
    "AuthConfig": "crates/spac-rpc/src/auth.rs",
    "TlsConfig": "crates/spac-rpc/src/tls.rs",
    "ReplacementConfig": "crates/spac-core/src/replacement.rs",
    "AlgoConfig": "crates/spac-model/src/trainers.rs",
    "DdpgConfig": "crates/spac-model/src/ddpg/config.rs",
    "PpoConfig": "crates/spac-model/src/ppo.rs",
    "AdamConfig": "crates/spac-model/src/adam.rs",
    "NoiseConfig": "crates/spac-model/src/noise.rs",
}
NESTED = {"net": "NetConfig", "auth": "AuthConfig", "tls": "TlsConfig", "replacement": "ReplacementConfig",
          "model": "AlgoConfig", "ddpg": "DdpgConfig", "ppo": "PpoConfig", "actor_adam": "AdamConfig",
          "critic_adam": "AdamConfig", "adam": "AdamConfig", "noise": "NoiseConfig"}


def struct_fields(root, name):
    src = (root / STRUCTS[name]).read_text()
    m = re.search(r"pub struct " + name + r"\s*\{(.*?)\n\}", src, re.S)
    if not m:
        raise SystemExit(f"cannot find struct {name} in {STRUCTS[name]}")
    return set(re.findall(r"^\s*pub (\w+):", m.group(1), re.M))


def check_table(root, table, struct, where):
    fields = struct_fields(root, struct)
    for k, v in table.items():
        if check(k in fields, f"{where}.{k} is a field of {struct}") and isinstance(v, dict) and k in NESTED:
            check_table(root, v, NESTED[k], f"{where}.{k}")


def check_configs(root):
    import tomllib

    root = Path(root)
    cfg = root / "deploy/k8s/base/config"
    print(f"policy: role configs in {cfg}")
    parsed = {}
    for role, struct in (("league", "LeagueConfig"), ("learner", "LearnerConfig"), ("worker", "WorkerConfig")):
        parsed[role] = tomllib.loads((cfg / f"{role}.toml").read_text())
        check_table(root, parsed[role], struct, role)
    for k in ("run_id", "game"):
        check(parsed["learner"].get(k) == parsed["worker"].get(k), f"learner and worker agree on {k}")
    check(parsed["worker"].get("seed_per_worker") is True,
          "worker: seed_per_worker = true (replicas of one Deployment share worker.toml's seed)")


# ---------------------------------------------------------------------------------------------
# dashboard: Grafana JSON and Prometheus config reference only metrics spac exports


def known_metrics(root):
    names = set()
    for line in (root / "deploy/grafana/metrics.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, typ = line.split()[:2]
            names.add(name)
            if typ == "summary":
                names |= {name + "_sum", name + "_count"}
    return names


def walk_panels(panels):
    for p in panels:
        yield p
        yield from walk_panels(p.get("panels", []))


def check_dashboard(root):
    import json
    import yaml

    root = Path(root)
    known = known_metrics(root)
    path = root / "deploy/grafana/spac.json"
    print(f"policy: dashboard {path} ({len(known)} known metric names)")
    try:
        d = json.loads(path.read_text())
    except ValueError as e:
        check(False, f"dashboard: valid JSON ({e})")
        return
    check(True, "dashboard: valid JSON")
    check(d.get("schemaVersion", 0) >= 39, f"dashboard: schemaVersion {d.get('schemaVersion')} >= 39")
    check(d.get("uid") == "spac" and d.get("id") is None, "dashboard: uid spac, no id (provisionable)")
    var = {v["name"]: v for v in d.get("templating", {}).get("list", [])}
    ds = var.get("datasource", {})
    check(ds.get("type") == "datasource" and ds.get("query") == "prometheus",
          "dashboard: ${datasource} Prometheus data source variable")
    q = var.get("run", {}).get("query")
    q = q.get("query") if isinstance(q, dict) else q
    check(q == "label_values(spac_learner_updates_total, run)", f"dashboard: run variable from {q}")
    panels = [p for p in walk_panels(d.get("panels", [])) if p.get("type") != "row"]
    ids = [p.get("id") for p in walk_panels(d.get("panels", []))]
    check(len(ids) == len(set(ids)), "dashboard: panel ids unique")
    exprs = 0
    for p in panels:
        where = f"dashboard panel {p.get('title')!r}"
        dss = [p.get("datasource")] + [t.get("datasource") for t in p.get("targets", [])]
        check(all(x == {"type": "prometheus", "uid": "${datasource}"} for x in dss), f"{where}: uses ${{datasource}}")
        check(bool(p.get("targets")), f"{where}: has queries")
        for t in p.get("targets", []):
            exprs += 1
            used = set(re.findall(r"\bspac_\w+", t.get("expr", "")))
            check(bool(used) and used <= known,
                  f"{where} {t.get('refId')}: metrics known ({', '.join(sorted(used - known)) or 'ok'})")
    check(exprs > 0, f"dashboard: {exprs} queries")

    prom = root / "deploy/prometheus/prometheus.yml"
    compose = yaml.safe_load((root / "deploy/compose.yaml").read_text())
    services = compose.get("services", {})
    serving = {n for n, s in services.items()
               if f"--metrics-addr=0.0.0.0:{METRICS_PORT}" in (s.get("command") or [])}
    cfg = yaml.safe_load(prom.read_text())
    targets = {t for j in cfg.get("scrape_configs", []) for sc in j.get("static_configs", [])
               for t in sc.get("targets", [])}
    spac_targets = {t for t in targets if t.split(":")[0] in services}
    check(bool(serving) and {f"{n}:{METRICS_PORT}" for n in serving} == spac_targets,
          f"prometheus.yml scrapes every compose service serving metrics ({', '.join(sorted(spac_targets))})")


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "manifests":
        overlay = sys.argv[sys.argv.index("--overlay") + 1] if "--overlay" in sys.argv else "dev"
        check_manifests(sys.argv[2], overlay)
    elif len(sys.argv) == 3 and sys.argv[1] == "configs":
        check_configs(sys.argv[2])
    elif len(sys.argv) == 3 and sys.argv[1] == "dashboard":
        check_dashboard(sys.argv[2])
    else:
        raise SystemExit(__doc__)
    if failures:
        print(f"policy: {len(failures)} check(s) FAILED")
        sys.exit(1)
    print("policy: all checks passed")
