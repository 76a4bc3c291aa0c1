//! The viewer under load, timed: the load of `tests/viewer.rs` (8 clients, a slow reader)
//! against a running server (`clipgrasp serve`), for a time, with the latency and memory limits
//! that a test cannot hold on a busy machine. `bench/viewer_load.sh` builds the test's run,
//! starts the server and runs this:
//!
//!     load <URL> --query <TEXT> [--seconds 12] [--clients 8] [--pid <server pid>]
//!          [--max-worst-s S] [--max-rss-growth-mb 200] [--min-requests N]
//!
//! After a warm-up (one render with the query, one query: every cache filled once), for
//! `--seconds`: a slow reader asks for a 512 px render and reads 256 bytes every 100 ms, and
//! each client loops a 48 px render, a 128 px render with the query, the query and a malformed
//! query (400 expected). Prints the requests, errors, worst, median and p95 latency (all and
//! per kind), the slow reader's bytes and the server's RSS (`/proc/<pid>/status`: at the
//! start, the end and the most sampled once a second), then one JSON line. Exits 1 when there
//! were errors or a limit was exceeded: the worst request over `--max-worst-s` (default half
//! the run, at least 4 s), RSS grown by more than `--max-rss-growth-mb`, fewer than
//! `--min-requests` requests (default 3 per client: the clients were stalled), or nothing
//! read by the slow reader.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

type Error = Box<dyn std::error::Error>;

struct Options {
    url: String,
    query: String,
    seconds: u64,
    clients: usize,
    pid: Option<u32>,
    max_worst_s: f64,
    max_rss_growth_mb: f64,
    min_requests: usize,
}

fn parse_args() -> Result<Options, Error> {
    let usage = "usage: load <URL> --query <TEXT> [--seconds 12] [--clients 8] [--pid PID] \
                 [--max-worst-s S] [--max-rss-growth-mb MB] [--min-requests N]";
    let mut url = None;
    let (mut query, mut seconds, mut clients, mut pid) = (None, 12u64, 8usize, None);
    let (mut max_worst_s, mut max_rss_growth_mb, mut min_requests) = (None, 200.0, None);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || {
            args.next()
                .ok_or_else(|| format!("{a} needs a value; {usage}"))
        };
        match a.as_str() {
            "--query" => query = Some(value()?),
            "--seconds" => seconds = value()?.parse()?,
            "--clients" => clients = value()?.parse::<usize>()?.max(1),
            "--pid" => pid = Some(value()?.parse()?),
            "--max-worst-s" => max_worst_s = Some(value()?.parse()?),
            "--max-rss-growth-mb" => max_rss_growth_mb = value()?.parse()?,
            "--min-requests" => min_requests = Some(value()?.parse()?),
            s if s.starts_with("--") => return Err(format!("unknown option {s}; {usage}").into()),
            _ if url.is_none() => url = Some(a.trim_end_matches('/').to_string()),
            _ => return Err(usage.into()),
        }
    }
    Ok(Options {
        url: url.ok_or(usage)?,
        query: query.ok_or(usage)?,
        seconds,
        clients,
        pid,
        // The limits the test held: half the run (at least 4 s), 200 MB, 3 requests a client.
        max_worst_s: max_worst_s.unwrap_or((seconds.max(8) / 2) as f64),
        max_rss_growth_mb,
        min_requests: min_requests.unwrap_or(3 * clients),
    })
}

/// Resident memory of a process, in bytes (`None`: no such process).
fn rss(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map(|kb| kb * 1024)
}

/// One request: its status, or why there was none.
fn post(agent: &ureq::Agent, url: &str, body: &str) -> Result<(u16, String, Vec<u8>), String> {
    let resp = match agent
        .post(url)
        .set("Content-Type", "application/json")
        .send_string(body)
    {
        Ok(r) | Err(ureq::Error::Status(_, r)) => r,
        Err(e) => return Err(format!("transport: {e}")),
    };
    let (status, ct) = (resp.status(), resp.content_type().to_string());
    let mut bytes = Vec::new();
    resp.into_reader()
        .take(64 << 20)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("body: {e}"))?;
    Ok((status, ct, bytes))
}

const KINDS: [&str; 4] = [
    "render 48 px",
    "render 128 px + query",
    "query",
    "malformed",
];

/// Latencies (seconds) of one kind, with the errors among them.
#[derive(Default, Clone)]
struct Kind {
    seconds: Vec<f64>,
    errors: usize,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((p * sorted.len() as f64) as usize).min(sorted.len() - 1)]
}

fn summary(name: &str, k: &Kind) -> (String, serde_json::Value) {
    let mut s = k.seconds.clone();
    s.sort_by(f64::total_cmp);
    let (p50, p95, max) = (
        percentile(&s, 0.5),
        percentile(&s, 0.95),
        s.last().copied().unwrap_or(f64::NAN),
    );
    let line = format!(
        "{name:>22}: {:5} requests, {} errors, median {:.3} s, p95 {:.3} s, worst {:.3} s",
        s.len(),
        k.errors,
        p50,
        p95,
        max
    );
    let json = serde_json::json!({ "requests": s.len(), "errors": k.errors,
        "p50_s": p50, "p95_s": p95, "max_s": max });
    (line, json)
}

fn main() -> Result<(), Error> {
    let o = parse_args()?;
    let agent = ureq::AgentBuilder::new()
        .timeout(Duration::from_secs(120))
        .build();
    let scene: serde_json::Value = agent
        .get(&format!("{}/api/scene", o.url))
        .call()?
        .into_json()?;
    let camera = |side: u32| -> Result<serde_json::Value, Error> {
        let mut c = scene["cameras"][0].clone();
        c.as_object_mut()
            .ok_or("no camera in /api/scene")?
            .remove("name");
        c["width"] = side.into();
        c["height"] = side.into();
        Ok(c)
    };
    let q = serde_json::json!({ "query": o.query });
    let small = serde_json::json!({ "camera": camera(48)? }).to_string();
    let full = serde_json::json!({ "camera": camera(128)?, "query": q }).to_string();
    let big = serde_json::json!({ "camera": camera(512)? }).to_string();
    // Warm-up: every cache (surface cloud, grounding, text) filled once.
    for (path, body) in [("/api/render", &full), ("/api/query", &q.to_string())] {
        let (status, _, bytes) = post(&agent, &format!("{}{path}", o.url), body)?;
        if status != 200 {
            let text = String::from_utf8_lossy(&bytes[..bytes.len().min(200)]).into_owned();
            return Err(format!("warm-up {path}: {status} {text}").into());
        }
    }
    let rss_start = o.pid.and_then(rss);
    let rss_max = Arc::new(Mutex::new(rss_start.unwrap_or(0)));
    let running = Arc::new(AtomicBool::new(true));
    let sampler = o.pid.map(|pid| {
        let (rss_max, running) = (rss_max.clone(), running.clone());
        std::thread::spawn(move || {
            while running.load(Ordering::Relaxed) {
                if let (Some(r), Ok(mut m)) = (rss(pid), rss_max.lock()) {
                    *m = (*m).max(r);
                }
                std::thread::sleep(Duration::from_secs(1));
            }
        })
    });
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs(o.seconds);
    // The slow reader: a large image, 256 bytes every 100 ms, for the whole run.
    let host = o
        .url
        .strip_prefix("http://")
        .ok_or("the URL must start with http://")?
        .to_string();
    let slow = std::thread::spawn(move || -> Result<usize, String> {
        let mut s = TcpStream::connect(&host).map_err(|e| format!("connect {host}: {e}"))?;
        write!(
            s,
            "POST /api/render HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{big}",
            big.len()
        )
        .map_err(|e| format!("send: {e}"))?;
        let (mut buf, mut read) = ([0u8; 256], 0usize);
        while Instant::now() < deadline {
            match s.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => read += n,
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Ok(read)
    });
    let kinds = Arc::new(Mutex::new(vec![Kind::default(); KINDS.len()]));
    let samples = Arc::new(Mutex::new(Vec::<String>::new()));
    let clients: Vec<_> = (0..o.clients)
        .map(|i| {
            let (kinds, samples, agent) = (kinds.clone(), samples.clone(), agent.clone());
            let (small, full, q, url) = (small.clone(), full.clone(), q.to_string(), o.url.clone());
            std::thread::spawn(move || {
                let mut k = i;
                while Instant::now() < deadline {
                    let kind = k % KINDS.len();
                    let (path, body, want) = match kind {
                        0 => ("/api/render", small.as_str(), 200),
                        1 => ("/api/render", full.as_str(), 200),
                        2 => ("/api/query", q.as_str(), 200),
                        _ => ("/api/query", "{broken", 400),
                    };
                    let t = Instant::now();
                    let r = post(&agent, &format!("{url}{path}"), body);
                    let s = t.elapsed().as_secs_f64();
                    let wrong = match r {
                        Ok((status, _, _)) if status == want => None,
                        Ok((status, _, b)) => Some(format!(
                            "{path}: {status} (want {want}) {}",
                            String::from_utf8_lossy(&b[..b.len().min(120)])
                        )),
                        Err(e) => Some(format!("{path}: {e}")),
                    };
                    if let Ok(mut all) = kinds.lock() {
                        all[kind].seconds.push(s);
                        all[kind].errors += usize::from(wrong.is_some());
                    }
                    if let (Some(w), Ok(mut v)) = (wrong, samples.lock()) {
                        if v.len() < 10 {
                            v.push(w);
                        }
                    }
                    k += 1;
                }
            })
        })
        .collect();
    for c in clients {
        c.join().map_err(|_| "a client panicked")?;
    }
    let slow = slow.join().map_err(|_| "the slow reader panicked")?;
    let elapsed = t0.elapsed().as_secs_f64();
    running.store(false, Ordering::Relaxed);
    if let Some(s) = sampler {
        s.join().map_err(|_| "the RSS sampler panicked")?;
    }
    let rss_end = o.pid.and_then(rss);
    let rss_max = rss_max
        .lock()
        .map(|m| *m)
        .unwrap_or(0)
        .max(rss_end.unwrap_or(0));

    let kinds = kinds.lock().map_err(|_| "lock")?.clone();
    let all = Kind {
        seconds: kinds.iter().flat_map(|k| k.seconds.clone()).collect(),
        errors: kinds.iter().map(|k| k.errors).sum(),
    };
    let (n, errors) = (all.seconds.len(), all.errors);
    println!(
        "{n} requests in {elapsed:.1} s by {} clients ({:.2}/s), {errors} errors",
        o.clients,
        n as f64 / elapsed
    );
    let mut per_kind = serde_json::Map::new();
    for (name, k) in KINDS.iter().zip(&kinds) {
        let (line, json) = summary(name, k);
        println!("{line}");
        per_kind.insert(name.to_string(), json);
    }
    let (line, total) = summary("all", &all);
    println!("{line}");
    for s in samples.lock().map_err(|_| "lock")?.iter() {
        println!("error: {s}");
    }
    let slow_bytes = match &slow {
        Ok(b) => {
            println!("slow reader (512 px, 256 B every 100 ms): {b} bytes");
            *b
        }
        Err(e) => {
            println!("slow reader: {e}");
            0
        }
    };
    let mb = |b: Option<u64>| b.map(|b| b as f64 / 1e6);
    let growth = match (rss_start, rss_end) {
        (Some(a), Some(b)) => Some((b as f64 - a as f64) / 1e6),
        _ => None,
    };
    match (rss_start, rss_end) {
        (Some(a), Some(b)) => println!(
            "server RSS: {:.0} MB at the start, {:.0} MB at the end ({:+.0} MB), {:.0} MB at most",
            a as f64 / 1e6,
            b as f64 / 1e6,
            growth.unwrap_or(0.0),
            rss_max as f64 / 1e6
        ),
        _ if o.pid.is_some() => println!("server RSS: no /proc/<pid>/status"),
        _ => println!("server RSS: not measured (no --pid)"),
    }
    let worst = total["max_s"].as_f64().unwrap_or(f64::NAN);
    let mut over = Vec::new();
    if errors > 0 {
        over.push(format!("{errors} errors"));
    }
    if n < o.min_requests {
        over.push(format!(
            "{n} requests, under {} (the clients were stalled)",
            o.min_requests
        ));
    }
    // NaN (no request at all) fails too.
    if worst.is_nan() || worst >= o.max_worst_s {
        over.push(format!(
            "worst request {worst:.2} s, limit {:.2} s",
            o.max_worst_s
        ));
    }
    if let Some(g) = growth {
        if g > o.max_rss_growth_mb {
            over.push(format!(
                "RSS grew {g:.0} MB, limit {:.0} MB",
                o.max_rss_growth_mb
            ));
        }
    }
    if slow_bytes == 0 {
        over.push("the slow reader got nothing".into());
    }
    let report = serde_json::json!({
        "ok": over.is_empty(), "url": o.url, "query": o.query, "seconds": o.seconds,
        "clients": o.clients, "requests": n, "errors": errors, "all": total, "kinds": per_kind,
        "slow_reader_bytes": slow_bytes,
        "rss_mb": { "start": mb(rss_start), "end": mb(rss_end), "max": mb(o.pid.map(|_| rss_max)) },
        "limits": { "max_worst_s": o.max_worst_s, "max_rss_growth_mb": o.max_rss_growth_mb,
            "min_requests": o.min_requests },
        "over": over,
    });
    println!("{report}");
    if !over.is_empty() {
        eprintln!("load: over the limits: {}", over.join("; "));
        std::process::exit(1);
    }
    Ok(())
}
