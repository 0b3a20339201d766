//! Beyond one machine: `fame eval --shard K/N` slices merged by `fame report` equal one run of
//! the same protocol, byte for byte; mixed protocols, missing and duplicated trials are refused by
//! name; a Slurm job array (a single-node cluster this test sets up from Debian's slurm-wlm,
//! needs root) runs the sweep and its dependent merge, which equal the direct run; the Kubernetes
//! recipe passes the API's schemas (strict) and its pods' shell runs the right shard.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

mod common;

const FAME: &str = env!("CARGO_BIN_EXE_fame");

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A small sweep: two controllers, two configurations, 7 trials of 1 s (28 trials).
fn sweep_args() -> Vec<String> {
    let policies = concat!(env!("CARGO_MANIFEST_DIR"), "/policies");
    ["--controllers", "com_balance,force_balance", "--configs", "C1,C3", "--trials", "7", "--horizon", "1"]
        .iter()
        .map(|s| s.to_string())
        .chain(["--policies".to_string(), policies.to_string()])
        .collect()
}

fn fame(args: &[String], extra: &[&str]) -> std::process::Output {
    Command::new(FAME).args(args).args(extra).output().unwrap()
}

fn ok(output: std::process::Output) -> String {
    let text = String::from_utf8_lossy(&output.stdout).to_string() + &String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{text}");
    text
}

fn eval(out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["eval".to_string()];
    args.extend(sweep_args());
    args.extend(["--out".to_string(), out.display().to_string(), "--jobs".into(), "1".into()]);
    ok(fame(&args, extra))
}

fn report(out: &Path, folders: &[PathBuf]) -> std::process::Output {
    let mut args = vec!["report".to_string(), "--out".to_string(), out.display().to_string()];
    args.extend(folders.iter().map(|f| f.display().to_string()));
    fame(&args, &[])
}

/// The sorted lines of a run's `trials.jsonl`.
fn sorted_trials(run: &Path) -> Vec<String> {
    let mut lines: Vec<String> =
        std::fs::read_to_string(run.join("trials.jsonl")).unwrap().lines().map(String::from).collect();
    lines.sort();
    lines
}

/// The merged reports equal the single run's: `results.csv` and `results.md` byte for byte,
/// the trials line for line (sorted: workers finish in any order), the figures alike.
fn assert_same_as(single: &Path, merged: &Path) {
    for file in ["results.csv", "results.md"] {
        let (a, b) = (std::fs::read(single.join(file)).unwrap(), std::fs::read(merged.join(file)).unwrap());
        assert!(a == b, "{file} differs:\n{}\n---\n{}", String::from_utf8_lossy(&a), String::from_utf8_lossy(&b));
    }
    assert_eq!(sorted_trials(single), sorted_trials(merged));
    assert_eq!(sorted_trials(merged).len(), 28);
    let figures = |run: &Path| {
        let mut names: Vec<String> = std::fs::read_dir(run.join("figures"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
            .collect();
        names.sort();
        names
    };
    assert_eq!(figures(single), figures(merged));
}

#[test]
fn shards_merge_into_the_single_runs_results() {
    let dir = tmp("cluster-shards");
    let single = dir.join("single");
    eval(&single, &[]);
    let shards: Vec<PathBuf> = (0..3).map(|k| dir.join(format!("shard-{k}"))).collect();
    let mut sizes = Vec::new();
    for (k, shard) in shards.iter().enumerate() {
        let printed = eval(shard, &["--shard", &format!("{k}/3")]);
        assert!(printed.contains(&format!("shard {k}/3")), "{printed}");
        assert!(!shard.join("results.md").exists(), "a shard alone writes no table");
        sizes.push(sorted_trials(shard).len());
    }
    assert_eq!(sizes.iter().sum::<usize>(), 28);
    assert!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1, "balanced: {sizes:?}");
    let merged = dir.join("merged");
    ok(report(&merged, &shards));
    assert_same_as(&single, &merged);

    // Refused, by name: a shard missing, a shard twice, a shard of another protocol.
    let error = |output: std::process::Output| {
        assert!(!output.status.success());
        String::from_utf8_lossy(&output.stderr).to_string()
    };
    let missing = error(report(&dir.join("m1"), &shards[..2]));
    assert!(missing.contains("trials missing: 9 ("), "{missing}");
    let twice = error(report(&dir.join("m2"), &[shards[0].clone(), shards[1].clone(), shards[1].clone()]));
    assert!(twice.contains("shard 1/3 given twice"), "{twice}");
    let overlapping = error(report(&dir.join("m3"), &[single.clone(), shards[0].clone()]));
    assert!(overlapping.contains("trials found more than once: 10"), "{overlapping}");
    let other = dir.join("other-seed");
    eval(&other, &["--shard", "2/3", "--seed", "8"]);
    let mixed = error(report(&dir.join("m4"), &[shards[0].clone(), shards[1].clone(), other]));
    assert!(mixed.contains("ran another protocol"), "{mixed}");
}

/// Slurm's daemons for one test, stopped by their PIDs when it ends (however it ends).
struct SlurmCluster {
    dir: PathBuf,
    conf: PathBuf,
    pids: Vec<u32>,
}

impl Drop for SlurmCluster {
    fn drop(&mut self) {
        for name in ["slurmd.pid", "slurmctld.pid", "munge/munged.pid"] {
            if let Some(pid) = std::fs::read_to_string(self.dir.join(name)).ok().and_then(|p| p.trim().parse().ok()) {
                self.pids.push(pid);
            }
        }
        for pid in &self.pids {
            let _ = Command::new("kill").arg(pid.to_string()).status();
        }
        // Gone before the test ends (a few seconds at most).
        let began = Instant::now();
        while self.pids.iter().any(|pid| Path::new(&format!("/proc/{pid}")).exists())
            && began.elapsed() < Duration::from_secs(10)
        {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let began = Instant::now();
    while !done() {
        assert!(began.elapsed() < timeout, "{what}: not after {timeout:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// munged, slurmctld and slurmd on this machine (root), on free ports, with a minimal
/// configuration: one node with this machine's CPUs, one partition.
fn start_cluster(dir: &Path) -> SlurmCluster {
    for daemon in ["/usr/sbin/munged", "/usr/sbin/slurmctld", "/usr/sbin/slurmd", "/usr/bin/sbatch"] {
        assert!(
            Path::new(daemon).exists(),
            "{daemon} is missing: the Slurm test needs Debian's slurm-wlm (apt-get install slurm-wlm; .ci/run does)"
        );
    }
    let munge = dir.join("munge");
    for sub in ["state", "spool", "munge"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&munge, std::fs::Permissions::from_mode(0o711)).unwrap();
    let key: Vec<u8> = (0..1024).map(|i| (i * 7919 % 251) as u8 ^ rand::random::<u8>()).collect();
    std::fs::write(munge.join("munge.key"), key).unwrap();
    std::fs::set_permissions(munge.join("munge.key"), std::fs::Permissions::from_mode(0o400)).unwrap();
    let socket = munge.join("munge.sock");
    let cluster = SlurmCluster { dir: dir.to_path_buf(), conf: dir.join("slurm.conf"), pids: Vec::new() };
    let status = Command::new("/usr/sbin/munged")
        .arg("--force")
        .arg(format!("--socket={}", socket.display()))
        .arg(format!("--key-file={}", munge.join("munge.key").display()))
        .arg(format!("--pid-file={}", munge.join("munged.pid").display()))
        .arg(format!("--log-file={}", munge.join("munged.log").display()))
        .arg(format!("--seed-file={}", munge.join("munged.seed").display()))
        .status()
        .unwrap();
    assert!(status.success(), "munged did not start (the Slurm test needs root)");
    let host = String::from_utf8(Command::new("hostname").output().unwrap().stdout).unwrap().trim().to_string();
    let cpus = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let d = dir.display();
    let conf = format!(
        "ClusterName=fametest\nSlurmctldHost={host}(127.0.0.1)\nSlurmUser=root\nSlurmdUser=root\nAuthType=auth/munge\n\
         AuthInfo=socket={socket}\nCredType=cred/munge\nStateSaveLocation={d}/state\nSlurmdSpoolDir={d}/spool\n\
         SlurmctldPidFile={d}/slurmctld.pid\nSlurmdPidFile={d}/slurmd.pid\nSlurmctldPort={}\nSlurmdPort={}\n\
         ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\nSchedulerType=sched/backfill\n\
         SelectType=select/cons_tres\nSelectTypeParameters=CR_CPU\nReturnToService=2\nMpiDefault=none\n\
         SlurmctldLogFile={d}/slurmctld.log\nSlurmdLogFile={d}/slurmd.log\nJobAcctGatherType=jobacct_gather/none\n\
         AccountingStorageType=accounting_storage/none\n\
         NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=1000 State=UNKNOWN\n\
         PartitionName=fame Nodes={host} Default=YES MaxTime=30 State=UP\n",
        free_port(),
        free_port(),
        socket = socket.display(),
    );
    std::fs::write(&cluster.conf, conf).unwrap();
    // Loopback addresses and the node named explicitly: nothing depends on how the host name resolves.
    for (daemon, extra) in [("/usr/sbin/slurmctld", vec![]), ("/usr/sbin/slurmd", vec!["-N", host.as_str()])] {
        let status = Command::new(daemon)
            .arg("-f")
            .arg(&cluster.conf)
            .args(extra)
            .env("SLURM_CONF", &cluster.conf)
            .status()
            .unwrap();
        assert!(status.success(), "{daemon} did not start: see {d}");
    }
    wait_for("the node idle in sinfo", Duration::from_secs(30), || {
        let out = Command::new("sinfo").args(["-h", "-o", "%t"]).env("SLURM_CONF", &cluster.conf).output().unwrap();
        String::from_utf8_lossy(&out.stdout).trim() == "idle"
    });
    cluster
}

/// The documented recipe (`deploy/slurm/submit.sh`): a 4-task array, each task a shard, and a
/// merge job that waits for them (afterok); its merged reports equal the direct run's.
#[test]
fn a_slurm_job_array_runs_the_sweep_and_merges_it() {
    let dir = tmp("cluster-slurm");
    let cluster = start_cluster(&dir.join("slurm"));
    let direct = dir.join("direct");
    eval(&direct, &[]);
    let out = dir.join("sweep");
    let began = Instant::now();
    let submit = Command::new("bash")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/slurm/submit.sh"))
        .args(["4", &out.display().to_string(), "--cpus-per-task=1", "--"])
        .args(sweep_args())
        .env("SLURM_CONF", &cluster.conf)
        .env("FAME", FAME)
        .output()
        .unwrap();
    let ids = ok(submit);
    let merge_id = ids.split_whitespace().nth(1).expect("two job ids").to_string();
    wait_for("the merge job's reports", Duration::from_secs(300), || out.join("merged/results.md").is_file());
    // The merge job ran after the four shards, and none is left in the queue.
    wait_for("an empty queue", Duration::from_secs(30), || {
        let q = Command::new("squeue").args(["-h"]).env("SLURM_CONF", &cluster.conf).output().unwrap();
        q.stdout.is_empty()
    });
    let elapsed = began.elapsed().as_secs_f64();
    for k in 0..4 {
        assert!(out.join(format!("shard-{k}/trials.jsonl")).is_file(), "shard {k} ran");
    }
    let merge_log = std::fs::read_to_string(out.join("logs/merge.out")).unwrap();
    assert!(merge_log.contains("merged 28 trials from 4 folders"), "{merge_log}");
    assert_same_as(&direct, &out.join("merged"));
    println!("Slurm: 4-task array + merge job {merge_id} in {elapsed:.1} s; merged reports equal the direct run");
}

/// The Kubernetes recipe (`deploy/k8s`): every manifest passes the API's JSON schemas, strictly
/// (kubernetes-validate, Kubernetes 1.33; no cluster is available here); the Indexed Job has as
/// many completions as shards, and the pods' shell, run here with a stand-in `fame` that records
/// its arguments, gives completion index K the K-th shard and the merge every shard.
#[test]
fn the_kubernetes_recipe_validates_and_runs_the_right_shards() {
    let root = env!("CARGO_MANIFEST_DIR");
    let files: Vec<String> = ["eval-indexed-job.yaml", "merge-job.yaml", "results-volume.yaml"]
        .map(|f| format!("{root}/deploy/k8s/{f}"))
        .into();
    let mut args = vec!["1.33.0"];
    args.extend(files.iter().map(String::as_str));
    let printed = common::run_reference("k8s_check.py", &args);
    let resources: Vec<serde_json::Value> = printed.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(resources.len(), 3, "{printed}");
    let find = |name: &str| resources.iter().find(|r| r["name"] == name).unwrap()["resource"].clone();
    let (eval, merge) = (find("fame-eval"), find("fame-merge"));
    assert_eq!(eval["spec"]["completionMode"], "Indexed");
    let shards = eval["spec"]["completions"].as_u64().unwrap();
    let env_of = |job: &serde_json::Value, name: &str| -> String {
        job["spec"]["template"]["spec"]["containers"][0]["env"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == name)
            .unwrap()["value"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(env_of(&eval, "FAME_SHARDS"), shards.to_string(), "completions = shards");
    assert_eq!(env_of(&merge, "FAME_SHARDS"), shards.to_string(), "the merge reads every shard");
    assert_eq!(find("fame-results")["spec"]["accessModes"][0], "ReadWriteMany");

    // The pods' shell with a stand-in `fame` on PATH that writes down its arguments.
    let bin = tmp("cluster-k8s-bin");
    let record = bin.join("args.txt");
    std::fs::write(bin.join("fame"), format!("#!/bin/sh\nprintf '%s\\n' \"$@\" > {}\n", record.display())).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(bin.join("fame"), std::fs::Permissions::from_mode(0o755)).unwrap();
    let run_pod = |job: &serde_json::Value, index: Option<u64>| -> Vec<String> {
        let container = &job["spec"]["template"]["spec"]["containers"][0];
        let command: Vec<&str> = container["command"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
        let mut pod = Command::new(command[0]);
        pod.args(&command[1..]).arg(container["args"][0].as_str().unwrap());
        for e in container["env"].as_array().unwrap() {
            pod.env(e["name"].as_str().unwrap(), e["value"].as_str().unwrap());
        }
        if let Some(k) = index {
            pod.env("JOB_COMPLETION_INDEX", k.to_string());
        }
        let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap());
        assert!(pod.env("PATH", path).status().unwrap().success());
        std::fs::read_to_string(&record).unwrap().lines().map(String::from).collect()
    };
    let shard = run_pod(&eval, Some(3));
    let after = |flag: &str, args: &[String]| args[args.iter().position(|a| a == flag).unwrap() + 1].clone();
    assert_eq!(shard[0], "eval");
    assert_eq!(after("--shard", &shard), format!("3/{shards}"));
    assert_eq!(after("--out", &shard), "/results/paper-protocol/shard-3");
    let merged = run_pod(&merge, None);
    let expected: Vec<String> = ["report", "--out", "/results/paper-protocol/merged"]
        .iter()
        .map(|s| s.to_string())
        .chain((0..shards).map(|k| format!("/results/paper-protocol/shard-{k}")))
        .collect();
    assert_eq!(merged, expected);
}

/// A probe sweep (five envelope probes) run whole equals its two shards merged by `fame report`:
/// `sweep.md` and `probes.jsonl` byte for byte; a missing shard is named.
#[test]
fn probe_sweep_shards_merge_into_the_whole_sweep() {
    let dir = tmp("cluster-sweep");
    let file = dir.join("sweep.toml");
    let mut text = String::from("directions = 2\nmax_force_n = 60.0\ntolerance_n = 15.0\nhorizon_s = 1.0\n");
    for (controller, config, hands) in [
        ("com_balance", "C1", "both"),
        ("force_balance", "C1", "both"),
        ("com_balance", "C5", "left"),
        ("force_balance", "C5", "right"),
        ("com_balance", "C3", "right"),
    ] {
        text += &format!("[[probe]]\ncontroller = \"{controller}\"\nconfig = \"{config}\"\nhands = \"{hands}\"\n");
    }
    std::fs::write(&file, text).unwrap();
    let sweep = |out: &Path, shard: Option<&str>| {
        let mut args: Vec<String> = ["probe", "sweep", "--jobs", "1", "--file"].map(String::from).into();
        args.extend([file.display().to_string(), "--out".into(), out.display().to_string()]);
        if let Some(s) = shard {
            args.extend(["--shard".to_string(), s.to_string()]);
        }
        ok(fame(&args, &[]))
    };
    let whole = dir.join("whole");
    let table = sweep(&whole, None);
    assert!(table.contains("| 4 | com_balance | C3 | Right |"), "{table}");
    let shards = [dir.join("s0"), dir.join("s1")];
    sweep(&shards[0], Some("0/2"));
    sweep(&shards[1], Some("1/2"));
    let lines = |p: &Path| std::fs::read_to_string(p.join("probes.jsonl")).unwrap().lines().count();
    assert_eq!((lines(&shards[0]), lines(&shards[1])), (3, 2));
    let merged = dir.join("merged");
    ok(report(&merged, &shards));
    for f in ["sweep.md", "probes.jsonl"] {
        assert_eq!(std::fs::read(whole.join(f)).unwrap(), std::fs::read(merged.join(f)).unwrap(), "{f} differs");
    }
    let missing = report(&dir.join("m"), &shards[..1]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("probes missing: [1, 3]"));
}

/// A bundle given by path runs in the shards and merges (its variant's paper column included);
/// a shard that ran other bundle files under the same name is refused.
#[test]
fn shards_of_a_bundle_by_path_merge_and_other_weights_are_refused() {
    let dir = tmp("cluster-bundle");
    let bundle = dir.join("mine");
    let status = Command::new(FAME).args(["bundle", "fixture", "--variant", "fame"]).arg(&bundle).status().unwrap();
    assert!(status.success());
    let run = |out: &Path, shard: &str| {
        let args: Vec<String> = [
            "eval",
            "--controllers",
            &format!("com_balance,mine={}", bundle.display()),
            "--configs",
            "C1",
            "--trials",
            "3",
            "--horizon",
            "0.5",
            "--jobs",
            "1",
            "--shard",
            shard,
            "--out",
            &out.display().to_string(),
        ]
        .map(String::from)
        .into();
        ok(fame(&args, &[]))
    };
    let shards = [dir.join("s0"), dir.join("s1")];
    run(&shards[0], "0/2");
    run(&shards[1], "1/2");
    let merged = dir.join("merged");
    let text = ok(report(&merged, &shards));
    assert!(text.contains("| mine | paper fame |"), "the variant's paper column: {text}");
    assert_eq!(sorted_trials(&merged).len(), 6);
    // The second shard again, after the bundle's weights changed.
    let actor = bundle.join("actor.onnx");
    let mut bytes = std::fs::read(&actor).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&actor, bytes).unwrap();
    let changed = dir.join("s1-changed");
    run(&changed, "1/2");
    let refused = report(&dir.join("m"), &[shards[0].clone(), changed]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("other bundle files"), "{refused:?}");
}
