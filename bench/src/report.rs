//! Figures of a measurement, as serialisable summaries and markdown tables.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::protocol::Figures;
use crate::suite::{Measurement, Status, us};
use crate::transports::floor;

/// Ratio of a transport's percentiles to a reference transport's.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Ratio {
    pub p50: f64,
    pub p99: f64,
}

/// Realtime figures, microseconds; `None` where not measured.
#[derive(Debug, Clone, Serialize)]
pub struct RealtimeSummary {
    /// `|tick period - nominal period|`, over the ticks of every round (for a build of the
    /// runtime without `--period-log`, whose report gives percentiles and not its samples:
    /// the worst round's).
    pub period_jitter_p99_us: Option<f64>,
    /// The median of the rounds' own p99s: a burst of the machine's that fell in one round,
    /// or on one transport's plant, does not decide it.
    pub period_jitter_p99_round_median_us: Option<f64>,
    /// Each round's p99.
    pub period_jitter_p99_rounds_us: Vec<f64>,
    pub period_jitter_max_us: Option<f64>,
    /// State published -> one agent's command in.
    pub command_latency_p99_us: Option<f64>,
    /// Time of use - publication of the state the command answers.
    pub command_age_p99_us: Option<f64>,
    pub deadline_misses: u64,
}

/// The round trip of the link between hosts, microseconds (worst round of each figure).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct LinkRttSummary {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

/// One transport's figures, microseconds.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub transport: String,
    pub n: usize,
    /// `ok`, `unavailable` or `failed`.
    pub status: &'static str,
    /// Why it is unavailable or failed.
    pub reason: Option<String>,
    /// True if the agents evaluate the control law.
    pub control_law: bool,
    pub ticks: u64,
    pub rounds: u32,
    pub p50_us: Option<f64>,
    pub p99_us: Option<f64>,
    pub p999_us: Option<f64>,
    pub max_us: Option<f64>,
    pub mean_us: Option<f64>,
    /// p50 of each round, us.
    pub round_p50_us: Vec<f64>,
    /// p99 of each round, us.
    pub round_p99_us: Vec<f64>,
    pub ticks_per_s: Option<f64>,
    /// CPU time of all the run's processes over wall time, percent (2 cores = 200 %).
    pub cpu_percent: Option<f64>,
    pub ratio_to_iceoryx2: Option<Ratio>,
    /// Ratios to the `floor` row (the best of the floor's variants at each figure).
    pub ratio_to_floor: Option<Ratio>,
    /// On the `floor` row: which of [`floor::VARIANTS`] gave each figure (`p50`, `p99`, and in
    /// realtime `period_jitter_p99`, `deadline_misses`, `cpu`).
    pub floor_best: Option<BTreeMap<&'static str, String>>,
    pub realtime: Option<RealtimeSummary>,
    /// `remote`: Zenoh's own round trip in the same rounds (the bridge's, state out -> the
    /// host's commands in).
    pub link_rtt_us: Option<LinkRttSummary>,
}

/// The machine a benchmark ran on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    pub nproc: usize,
    pub cpu: String,
    pub kernel: String,
    /// `/proc/loadavg` when the benchmark started.
    pub loadavg: String,
    /// `/proc/loadavg` when it ended.
    pub loadavg_end: String,
    /// The CPUs' wake-up latency limit in force at the start (PM QoS, the least of every
    /// process's request), microseconds; `None` when nobody asked for one (or it is unknown).
    pub cpu_latency_us: Option<u32>,
}

impl Machine {
    pub fn probe() -> Self {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let cpu = cpuinfo
            .lines()
            .find_map(|l| {
                l.strip_prefix("model name")
                    .and_then(|r| r.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let read = |p: &str| {
            std::fs::read_to_string(p)
                .map(|s| s.trim().to_string())
                .unwrap_or_else(|_| "unknown".into())
        };
        Self {
            nproc: std::thread::available_parallelism().map_or(0, |n| n.get()),
            cpu,
            kernel: read("/proc/sys/kernel/osrelease"),
            loadavg: read("/proc/loadavg"),
            loadavg_end: String::new(),
            // The kernel's value when no request is in force: 2000 s.
            cpu_latency_us: platform::power::cpu_latency_in_force()
                .filter(|&us| us < 2_000_000_000),
        }
    }

    /// Notes the load average at the end.
    pub fn finish(&mut self) {
        self.loadavg_end = std::fs::read_to_string("/proc/loadavg")
            .map(|s| s.trim().to_string())
            .unwrap_or_default();
    }

    /// One markdown line.
    pub fn line(&self) -> String {
        let latency = match self.cpu_latency_us {
            Some(us) => format!("at most {us} us (PM QoS)"),
            None => "unlimited".into(),
        };
        format!(
            "{} CPUs ({}), Linux {}, CPU wake-up latency {latency}, load average at start: {}, at end: {}",
            self.nproc, self.cpu, self.kernel, self.loadavg, self.loadavg_end
        )
    }
}

fn q(m: &Measurement, quantile: f64) -> Option<f64> {
    m.has_data()
        .then(|| us(m.cycle.value_at_quantile(quantile)))
}

fn ratio(m: &Measurement, reference: Option<&Measurement>) -> Option<Ratio> {
    let r = reference?;
    let (a50, a99, b50, b99) = (q(m, 0.5)?, q(m, 0.99)?, q(r, 0.5)?, q(r, 0.99)?);
    (b50 > 0.0 && b99 > 0.0).then(|| Ratio {
        p50: a50 / b50,
        p99: a99 / b99,
    })
}

/// Summaries of `ms` (one invocation, one `n`), with ratios to `iceoryx2` and the floor if those
/// are among them. The floor is a row of its own, `floor`, before its variants: at each figure
/// the best of them ([`floor_row`]).
pub fn summarize(ms: &[Measurement]) -> Vec<Summary> {
    let find = |name: &str| ms.iter().find(|m| m.transport == name && m.has_data());
    let iox = find("iceoryx2");
    let mut rows: Vec<Summary> = ms
        .iter()
        .map(|m| {
            let (status, reason) = match &m.status {
                Status::Ok => ("ok", None),
                Status::Unavailable(r) => ("unavailable", Some(r.clone())),
                Status::Failed(r) => ("failed", Some(r.clone())),
            };
            let secs = m.wall.as_secs_f64();
            Summary {
                transport: m.transport.to_string(),
                n: m.n,
                status,
                reason,
                control_law: m.carries_law,
                ticks: m.ticks,
                rounds: m.rounds,
                p50_us: q(m, 0.5),
                p99_us: q(m, 0.99),
                p999_us: q(m, 0.999),
                max_us: m.has_data().then(|| us(m.cycle.max())),
                mean_us: m.has_data().then(|| m.cycle.mean() / 1e3),
                round_p50_us: m.round_quantiles.iter().map(|q| q.0).collect(),
                round_p99_us: m.round_quantiles.iter().map(|q| q.1).collect(),
                ticks_per_s: (m.has_data() && secs > 0.0).then(|| m.ticks as f64 / secs),
                cpu_percent: m
                    .cpu
                    .filter(|_| m.has_data() && secs > 0.0)
                    .map(|c| 100.0 * c.as_secs_f64() / secs),
                ratio_to_iceoryx2: ratio(m, iox),
                ratio_to_floor: None,
                floor_best: None,
                realtime: m.realtime.as_ref().map(|rt| {
                    let jitter = rt.period_jitter.percentiles();
                    RealtimeSummary {
                        period_jitter_p99_us: jitter.map(|p| p.p99 / 1e3),
                        period_jitter_p99_round_median_us: median(&m.round_jitter_p99),
                        period_jitter_p99_rounds_us: m.round_jitter_p99.clone(),
                        period_jitter_max_us: jitter.map(|p| p.max / 1e3),
                        command_latency_p99_us: rt
                            .command_latency
                            .percentiles()
                            .map(|p| p.p99 / 1e3),
                        command_age_p99_us: rt
                            .command_age
                            .as_ref()
                            .and_then(Figures::percentiles)
                            .map(|p| p.p99 / 1e3),
                        deadline_misses: rt.deadline_misses,
                    }
                }),
                link_rtt_us: m.link_rtt.map(|rtt| LinkRttSummary {
                    p50: rtt.p50 / 1e3,
                    p99: rtt.p99 / 1e3,
                    max: rtt.max / 1e3,
                }),
            }
        })
        .collect();
    if let Some(floor) = floor_row(&rows) {
        for r in &mut rows {
            r.ratio_to_floor = match (r.p50_us, r.p99_us, floor.p50_us, floor.p99_us) {
                (Some(a50), Some(a99), Some(b50), Some(b99)) if b50 > 0.0 && b99 > 0.0 => {
                    Some(Ratio {
                        p50: a50 / b50,
                        p99: a99 / b99,
                    })
                }
                _ => None,
            };
        }
        let at = rows
            .iter()
            .position(|r| floor::VARIANTS.contains(&r.transport.as_str()))
            .unwrap_or(rows.len());
        let ratio_to_floor = Some(Ratio { p50: 1.0, p99: 1.0 });
        rows.insert(
            at,
            Summary {
                ratio_to_floor,
                ..floor
            },
        );
    }
    rows
}

/// The `floor` row: at each figure the best (least; most ticks per second) of the floor's
/// variants that ran ([`floor::VARIANTS`]), so that it is the limit at the median and in the
/// tail alike (the variant that polls longest wins the median at large n and loses the tail
/// on a loaded machine); [`Summary::floor_best`] says which variant gave which figure. `None`
/// if no variant ran.
pub fn floor_row(rows: &[Summary]) -> Option<Summary> {
    let variants: Vec<&Summary> = rows
        .iter()
        .filter(|r| floor::VARIANTS.contains(&r.transport.as_str()) && r.status == "ok")
        .filter(|r| r.p50_us.is_some())
        .collect();
    let mut best = BTreeMap::new();
    // The variant with the least `figure`, noted under `key`.
    let mut least = |key: &'static str, figure: &dyn Fn(&Summary) -> Option<f64>| {
        let winner = variants
            .iter()
            .filter_map(|r| Some((figure(r)?, *r)))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, r)| r)?;
        best.insert(key, winner.transport.clone());
        Some(winner)
    };
    let p50 = least("p50", &|r| r.p50_us)?;
    let p99 = least("p99", &|r| r.p99_us)?;
    let mut row = Summary {
        transport: "floor".into(),
        p99_us: p99.p99_us,
        p999_us: variants.iter().filter_map(|r| r.p999_us).reduce(f64::min),
        max_us: variants.iter().filter_map(|r| r.max_us).reduce(f64::min),
        mean_us: variants.iter().filter_map(|r| r.mean_us).reduce(f64::min),
        round_p99_us: p99.round_p99_us.clone(),
        ticks_per_s: variants
            .iter()
            .filter_map(|r| r.ticks_per_s)
            .reduce(f64::max),
        ..p50.clone()
    };
    if let Some(cpu) = least("cpu", &|r| r.cpu_percent) {
        row.cpu_percent = cpu.cpu_percent;
    }
    if let Some(rt) = &mut row.realtime {
        let jitter = |r: &Summary| r.realtime.as_ref().and_then(|x| x.period_jitter_p99_us);
        if let Some(w) = least("period_jitter_p99", &jitter) {
            rt.period_jitter_p99_us = jitter(w);
        }
        let median = |r: &Summary| {
            r.realtime
                .as_ref()
                .and_then(|x| x.period_jitter_p99_round_median_us)
        };
        if let Some(w) = least("period_jitter_p99_round_median", &median) {
            rt.period_jitter_p99_round_median_us = median(w);
            rt.period_jitter_p99_rounds_us = w
                .realtime
                .as_ref()
                .map_or_else(Vec::new, |x| x.period_jitter_p99_rounds_us.clone());
        }
        rt.period_jitter_max_us = variants
            .iter()
            .filter_map(|r| r.realtime.as_ref()?.period_jitter_max_us)
            .reduce(f64::min);
        let misses = |r: &Summary| r.realtime.as_ref().map(|x| x.deadline_misses as f64);
        if let Some(w) = least("deadline_misses", &misses) {
            rt.deadline_misses = w.realtime.as_ref().map_or(0, |x| x.deadline_misses);
        }
    }
    row.floor_best = Some(best);
    Some(row)
}

/// The median of `values` (the mean of the middle two of an even count); `None` if empty.
fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let mid = v.len() / 2;
    match v.len() {
        0 => None,
        len if len % 2 == 1 => Some(v[mid]),
        _ => Some((v[mid - 1] + v[mid]) / 2.0),
    }
}

/// The name of a row in a table: the floor with the variants that gave its figures.
fn label(r: &Summary) -> String {
    match &r.floor_best {
        Some(best) => {
            let short = |v: &str| v.strip_prefix("floor-").unwrap_or(v).to_string();
            let mut keys = vec![("p50", "p50"), ("p99", "p99")];
            if r.realtime.is_some() {
                keys = vec![
                    ("period_jitter_p99", "jitter"),
                    ("period_jitter_p99_round_median", "median"),
                    ("deadline_misses", "misses"),
                ];
            }
            let parts: Vec<String> = keys
                .iter()
                .filter_map(|(key, name)| Some(format!("{name} {}", short(best.get(key)?))))
                .collect();
            format!("floor ({})", parts.join(", "))
        }
        None => r.transport.clone(),
    }
}

/// A microsecond figure for a table: three decimals below 1 us (a realtime period's jitter is
/// tens of nanoseconds where the machine allows it), one below 100 us.
pub fn fmt_us(v: Option<f64>) -> String {
    match v {
        None => "-".into(),
        Some(v) if v < 1.0 => format!("{v:.3}"),
        Some(v) if v < 100.0 => format!("{v:.1}"),
        Some(v) => format!("{v:.0}"),
    }
}

/// `min-max` of per-round figures.
fn fmt_range(v: &[f64]) -> String {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if v.is_empty() {
        "-".into()
    } else {
        format!("{}-{}", fmt_us(Some(lo)), fmt_us(Some(hi)))
    }
}

fn fmt_ratio(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.2}"))
}

fn fmt_rate(v: Option<f64>) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.0}"))
}

/// The latency table of one `n`.
pub fn latency_table(rows: &[Summary]) -> String {
    let mut s = String::from(
        "| transport | p50 us | p99 us | p99.9 us | max us | p50 of rounds | p99 of rounds | ticks/s | CPU % | p50 / iceoryx2 | p99 / iceoryx2 | p50 / floor | p99 / floor |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        if r.status != "ok" {
            s.push_str(&format!(
                "| {} | {}: {} | | | | | | | | | | | |\n",
                r.transport,
                r.status,
                r.reason.as_deref().unwrap_or("")
            ));
            continue;
        }
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            label(r),
            fmt_us(r.p50_us),
            fmt_us(r.p99_us),
            fmt_us(r.p999_us),
            fmt_us(r.max_us),
            fmt_range(&r.round_p50_us),
            fmt_range(&r.round_p99_us),
            fmt_rate(r.ticks_per_s),
            fmt_rate(r.cpu_percent),
            fmt_ratio(r.ratio_to_iceoryx2.map(|x| x.p50)),
            fmt_ratio(r.ratio_to_iceoryx2.map(|x| x.p99)),
            fmt_ratio(r.ratio_to_floor.map(|x| x.p50)),
            fmt_ratio(r.ratio_to_floor.map(|x| x.p99)),
        ));
    }
    for r in rows {
        if let (Some(rtt), Some(p50)) = (r.link_rtt_us, r.p50_us) {
            s.push_str(&format!(
                "\n{}: Zenoh's own round trip in the same rounds (the bridge's, worst round of each figure): p50 {} us, p99 {} us, max {} us; cycle p50 / round trip p50 = {:.2}\n",
                r.transport,
                fmt_us(Some(rtt.p50)),
                fmt_us(Some(rtt.p99)),
                fmt_us(Some(rtt.max)),
                p50 / rtt.p50
            ));
        }
    }
    s
}

/// The scale table: p50 / p99 of every transport for every `n` (rows: n), then the runtime's
/// ratios to `floor` (and those of `iceoryx2-before`, when it ran) and udp's to the runtime.
pub fn scale_table(points: &[(usize, Vec<Summary>)]) -> String {
    let names: Vec<String> = points
        .first()
        .map(|(_, rows)| rows.iter().map(|r| r.transport.clone()).collect())
        .unwrap_or_default();
    let runtimes: Vec<&str> = ["iceoryx2", "iceoryx2-before"]
        .into_iter()
        .filter(|t| names.iter().any(|n| n == t))
        .collect();
    let mut s = String::from("| n |");
    for name in &names {
        s.push_str(&format!(" {name} p50 / p99 us |"));
    }
    for t in &runtimes {
        s.push_str(&format!(" {t} / floor p50, p99 |"));
    }
    s.push_str(" udp / iceoryx2 p50 | floor is |\n|---:|");
    s.push_str(&"---:|".repeat(names.len() + runtimes.len()));
    s.push_str("---:|---|\n");
    for (n, rows) in points {
        s.push_str(&format!("| {n} |"));
        for name in &names {
            match rows.iter().find(|r| &r.transport == name) {
                Some(r) if r.status == "ok" => {
                    s.push_str(&format!(" {} / {} |", fmt_us(r.p50_us), fmt_us(r.p99_us)))
                }
                Some(r) => s.push_str(&format!(" {} |", r.status)),
                None => s.push_str(" - |"),
            }
        }
        for t in &runtimes {
            let to_floor = rows
                .iter()
                .find(|r| r.transport == *t)
                .and_then(|r| r.ratio_to_floor);
            s.push_str(&format!(
                " {} |",
                to_floor.map_or_else(|| "-".into(), |r| format!("{:.2}, {:.2}", r.p50, r.p99))
            ));
        }
        let udp = rows.iter().find(|r| r.transport == "udp");
        let floor = rows.iter().find(|r| r.floor_best.is_some());
        s.push_str(&format!(
            " {} | {} |\n",
            fmt_ratio(udp.and_then(|r| r.ratio_to_iceoryx2).map(|r| r.p50)),
            floor.map_or_else(|| "-".into(), label),
        ));
    }
    s
}

/// The realtime table: one row per (rate, n, transport).
pub fn realtime_table(points: &[(f64, usize, Vec<Summary>)]) -> String {
    let mut s = String::from(
        "| rate Hz | n | transport | period jitter p99 us | jitter p99, median of the rounds us | jitter max us | command latency p99 us | command age p99 us | deadline misses | ticks | cycle p50 / p99 us | CPU % |\n\
         |---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for (rate, n, rows) in points {
        for r in rows {
            if r.status != "ok" {
                s.push_str(&format!(
                    "| {rate} | {n} | {} | {}: {} | | | | | | | | |\n",
                    r.transport,
                    r.status,
                    r.reason.as_deref().unwrap_or("")
                ));
                continue;
            }
            let rt = r.realtime.as_ref();
            s.push_str(&format!(
                "| {rate} | {n} | {} | {} | {} | {} | {} | {} | {} | {} | {} / {} | {} |\n",
                label(r),
                fmt_us(rt.and_then(|x| x.period_jitter_p99_us)),
                fmt_us(rt.and_then(|x| x.period_jitter_p99_round_median_us)),
                fmt_us(rt.and_then(|x| x.period_jitter_max_us)),
                fmt_us(rt.and_then(|x| x.command_latency_p99_us)),
                fmt_us(rt.and_then(|x| x.command_age_p99_us)),
                rt.map_or_else(|| "-".into(), |x| x.deadline_misses.to_string()),
                r.ticks,
                fmt_us(r.p50_us),
                fmt_us(r.p99_us),
                fmt_rate(r.cpu_percent),
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol;

    fn measured(transport: &'static str, cycles_us: &[u64]) -> Measurement {
        let mut cycle = protocol::ns_histogram();
        for &us in cycles_us {
            cycle.record(us * 1000).unwrap();
        }
        Measurement {
            transport,
            carries_law: false,
            n: 8,
            status: Status::Ok,
            ticks: cycles_us.len() as u64,
            cycle,
            wall: std::time::Duration::from_secs(1),
            cpu: None,
            rounds: 1,
            round_quantiles: Vec::new(),
            round_jitter_p99: Vec::new(),
            realtime: None,
            link_rtt: None,
        }
    }

    #[test]
    fn a_table_keeps_three_digits_of_a_figure_below_a_microsecond() {
        let shown: Vec<String> = [
            None,
            Some(0.0625),
            Some(0.9994),
            Some(1.04),
            Some(99.94),
            Some(417.6),
        ]
        .into_iter()
        .map(fmt_us)
        .collect();
        assert_eq!(shown, ["-", "0.062", "0.999", "1.0", "99.9", "418"]);
    }

    #[test]
    fn the_floor_is_the_best_variant_at_each_figure_and_the_ratios_are_to_it() {
        // 100 ticks each: p50 is the 50th, p99 the 99th.
        let many = |low: u64, high: u64| -> Vec<u64> {
            (0..100).map(|i| if i < 95 { low } else { high }).collect()
        };
        let ms = vec![
            measured("iceoryx2", &many(12, 40)),
            // Fast median and slow tail, slow median and fast tail, middling both.
            measured("floor-poll", &many(6, 400)),
            measured("floor-poll-per-agent", &many(15, 18)),
            measured("floor-poll-runtime", &many(8, 30)),
            measured("floor-block", &many(1, 2)),
        ];
        let rows = summarize(&ms);
        let names: Vec<&str> = rows.iter().map(|r| r.transport.as_str()).collect();
        assert_eq!(
            names,
            [
                "iceoryx2",
                "floor",
                "floor-poll",
                "floor-poll-per-agent",
                "floor-poll-runtime",
                "floor-block"
            ]
        );
        let floor = &rows[1];
        let near = |v: Option<f64>, want: f64| (v.unwrap() - want).abs() < 0.05 * want;
        assert!(
            near(floor.p50_us, 6.0) && near(floor.p99_us, 18.0),
            "{floor:?}"
        );
        let best = floor.floor_best.as_ref().unwrap();
        assert_eq!(best["p50"], "floor-poll");
        assert_eq!(best["p99"], "floor-poll-per-agent");
        let to_floor = rows[0].ratio_to_floor.unwrap();
        assert!((to_floor.p50 - 2.0).abs() < 0.01, "{to_floor:?}");
        assert!((to_floor.p99 - 40.0 / 18.0).abs() < 0.01, "{to_floor:?}");
        assert_eq!(label(floor), "floor (p50 poll, p99 poll-per-agent)");
        // floor-block is no variant: its faster figures do not make the floor.
        assert!(rows[5].ratio_to_floor.unwrap().p50 < 1.0);
    }

    /// A realtime measurement whose rounds had these period jitter p99s, us (each round's
    /// samples all at its p99, so that the pooled p99 is the worst round's).
    fn realtime(transport: &'static str, round_p99_us: &[u64]) -> Measurement {
        let mut jitter = protocol::ns_histogram();
        for &us in round_p99_us {
            for _ in 0..100 {
                jitter.record(us * 1000).unwrap();
            }
        }
        Measurement {
            realtime: Some(protocol::RealtimeStats {
                period_jitter: Figures::Samples(jitter),
                command_latency: Figures::empty(),
                command_age: None,
                deadline_misses: 0,
            }),
            round_jitter_p99: round_p99_us.iter().map(|&us| us as f64).collect(),
            ..measured(transport, &[10])
        }
    }

    #[test]
    fn a_round_s_burst_decides_the_pooled_jitter_but_not_the_median_of_the_rounds() {
        let ms = vec![
            // One round of three hit by a burst.
            realtime("iceoryx2", &[1, 900, 2]),
            realtime("floor-poll", &[3, 3, 4]),
            realtime("floor-poll-per-agent", &[500, 1, 1, 1]),
        ];
        let rows = summarize(&ms);
        let rt = |i: usize| rows[i].realtime.clone().unwrap();
        let near = |v: Option<f64>, want: f64| (v.unwrap() - want).abs() < 0.05 * want;
        assert!(near(rt(0).period_jitter_p99_us, 900.0), "{:?}", rt(0));
        assert_eq!(rt(0).period_jitter_p99_round_median_us, Some(2.0));
        // The floor: the pooled p99 of one variant, the median of another.
        let floor = &rows[1];
        assert!(near(rt(1).period_jitter_p99_us, 4.0), "{:?}", rt(1));
        assert_eq!(rt(1).period_jitter_p99_round_median_us, Some(1.0));
        assert_eq!(
            rt(1).period_jitter_p99_rounds_us,
            vec![500.0, 1.0, 1.0, 1.0]
        );
        let best = floor.floor_best.as_ref().unwrap();
        assert_eq!(best["period_jitter_p99"], "floor-poll");
        assert_eq!(
            best["period_jitter_p99_round_median"],
            "floor-poll-per-agent"
        );
        assert_eq!(median(&[]), None);
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
    }

    #[test]
    fn without_floor_variants_there_is_no_floor_row() {
        let rows = summarize(&[measured("iceoryx2", &[10]), measured("floor-block", &[80])]);
        assert_eq!(rows.len(), 2);
        assert!(rows.iter().all(|r| r.ratio_to_floor.is_none()));
    }
}
