//! The durable job journal: an append-only JSON-lines file, one record per job event, each
//! written and flushed to disk (`fdatasync`) before the event is acted on, so a crash or a
//! restart loses nothing that was reported.
//!
//! On open the journal is replayed: a job with a `started` record but no terminal record was
//! running when the process died and is marked `interrupted` (a record is appended saying so).
//! A torn last line (the process died mid-write) is cut off with a warning; a bad line anywhere
//! else is an error naming the file and line, because silently skipping history is worse.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// What happened to a job.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Event {
    Started,
    /// A stage finished (`stage` names it; `data` holds its result).
    Stage,
    Succeeded,
    Failed,
    Aborted,
    /// Found running when the journal was reopened.
    Interrupted,
}

impl Event {
    pub fn is_terminal(&self) -> bool {
        matches!(
            self,
            Event::Succeeded | Event::Failed | Event::Aborted | Event::Interrupted
        )
    }
}

/// One journal line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Record {
    /// Position in the journal, from 1.
    pub seq: u64,
    /// UNIX time (s).
    pub time: f64,
    pub job: String,
    pub event: Event,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<String>,
    #[serde(default, skip_serializing_if = "serde_json::Value::is_null")]
    pub data: serde_json::Value,
}

/// The state of a job as the journal tells it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct JobSummary {
    pub id: String,
    /// The last event (`started` or `stage` while running).
    pub state: Event,
    pub started: f64,
    pub ended: Option<f64>,
    /// The `started` record's data (the job's inputs).
    pub inputs: serde_json::Value,
    /// Stage name → its data, in the order they were recorded.
    pub stages: Vec<(String, serde_json::Value)>,
    /// The terminal record's data (outcome, error).
    pub outcome: serde_json::Value,
}

impl JobSummary {
    pub fn running(&self) -> bool {
        !self.state.is_terminal()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: not a journal record: {message}")]
    Corrupt {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}:{line}: record for job `{job}` out of order: {message}")]
    Order {
        path: PathBuf,
        line: usize,
        job: String,
        message: String,
    },
    #[error("job `{0}` is unknown")]
    UnknownJob(String),
    #[error("job `{job}` {message}")]
    State { job: String, message: String },
}

/// The open journal.
pub struct Journal {
    path: PathBuf,
    file: File,
    next_seq: u64,
    jobs: BTreeMap<String, JobSummary>,
    /// Job ids in the order they started.
    order: Vec<String>,
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

impl Journal {
    /// Opens (or creates) the journal at `path`, replays it and marks jobs that were running as
    /// interrupted. Returns the journal and the ids it marked.
    pub fn open(path: &Path) -> Result<(Journal, Vec<String>), JournalError> {
        let io = |source| JournalError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Some(dir) = path.parent() {
            if !dir.as_os_str().is_empty() {
                std::fs::create_dir_all(dir).map_err(io)?;
            }
        }
        let mut records = Vec::new();
        let mut good_len = 0u64;
        if path.exists() {
            let f = File::open(path).map_err(io)?;
            let mut reader = BufReader::new(f);
            let mut line = String::new();
            let mut n = 0;
            loop {
                line.clear();
                let read = reader.read_line(&mut line).map_err(io)?;
                if read == 0 {
                    break;
                }
                n += 1;
                if !line.ends_with('\n') {
                    tracing::warn!(
                        "{}:{n}: torn last record ({read} bytes) cut off",
                        path.display()
                    );
                    break;
                }
                match serde_json::from_str::<Record>(line.trim_end()) {
                    Ok(r) => {
                        records.push((n, r));
                        good_len += read as u64;
                    }
                    Err(e) => {
                        return Err(JournalError::Corrupt {
                            path: path.to_path_buf(),
                            line: n,
                            message: e.to_string(),
                        })
                    }
                }
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .truncate(false)
            .append(true)
            .open(path)
            .map_err(io)?;
        file.set_len(good_len).map_err(io)?;
        let mut j = Journal {
            path: path.to_path_buf(),
            file,
            next_seq: 1,
            jobs: BTreeMap::new(),
            order: Vec::new(),
        };
        for (line, r) in records {
            j.apply(&r).map_err(|message| JournalError::Order {
                path: path.to_path_buf(),
                line,
                job: r.job.clone(),
                message,
            })?;
            j.next_seq = r.seq + 1;
        }
        let running: Vec<String> = j
            .order
            .iter()
            .filter(|id| j.jobs[*id].running())
            .cloned()
            .collect();
        for id in &running {
            j.append(
                id,
                Event::Interrupted,
                None,
                serde_json::json!({ "reason": "the service stopped while the job ran" }),
            )?;
        }
        Ok((j, running))
    }

    fn apply(&mut self, r: &Record) -> Result<(), String> {
        match (&r.event, self.jobs.get_mut(&r.job)) {
            (Event::Started, None) => {
                self.order.push(r.job.clone());
                self.jobs.insert(
                    r.job.clone(),
                    JobSummary {
                        id: r.job.clone(),
                        state: Event::Started,
                        started: r.time,
                        ended: None,
                        inputs: r.data.clone(),
                        stages: Vec::new(),
                        outcome: serde_json::Value::Null,
                    },
                );
                Ok(())
            }
            (Event::Started, Some(_)) => Err("started twice".into()),
            (_, None) => Err(format!("{:?} before started", r.event)),
            (_, Some(job)) if job.state.is_terminal() => {
                Err(format!("{:?} after the job ended", r.event))
            }
            (Event::Stage, Some(job)) => {
                job.state = Event::Stage;
                job.stages.push((
                    r.stage.clone().unwrap_or_else(|| "stage".into()),
                    r.data.clone(),
                ));
                Ok(())
            }
            (ev, Some(job)) => {
                job.state = ev.clone();
                job.ended = Some(r.time);
                job.outcome = r.data.clone();
                Ok(())
            }
        }
    }

    /// Appends one record and flushes it to disk before returning.
    pub fn append(
        &mut self,
        job: &str,
        event: Event,
        stage: Option<&str>,
        data: serde_json::Value,
    ) -> Result<Record, JournalError> {
        let r = Record {
            seq: self.next_seq,
            time: now(),
            job: job.to_string(),
            event,
            stage: stage.map(str::to_string),
            data,
        };
        self.apply(&r).map_err(|message| JournalError::State {
            job: job.to_string(),
            message,
        })?;
        let mut line = serde_json::to_string(&r).expect("a record always serializes");
        line.push('\n');
        let io = |source| JournalError::Io {
            path: self.path.clone(),
            source,
        };
        self.file.write_all(line.as_bytes()).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.next_seq += 1;
        Ok(r)
    }

    pub fn job(&self, id: &str) -> Result<&JobSummary, JournalError> {
        self.jobs
            .get(id)
            .ok_or_else(|| JournalError::UnknownJob(id.to_string()))
    }

    /// Every job, oldest first.
    pub fn jobs(&self) -> impl Iterator<Item = &JobSummary> {
        self.order.iter().map(|id| &self.jobs[id])
    }

    /// The job that is running now, if any.
    pub fn running(&self) -> Option<&JobSummary> {
        self.jobs().find(|j| j.running())
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cell-journal-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d.join("journal.jsonl")
    }

    #[test]
    fn records_survive_reopen_and_running_jobs_become_interrupted() {
        let p = tmp("reopen");
        {
            let (mut j, marked) = Journal::open(&p).unwrap();
            assert!(marked.is_empty());
            j.append("job-1", Event::Started, None, json!({"program": "door"}))
                .unwrap();
            j.append(
                "job-1",
                Event::Stage,
                Some("localize"),
                json!({"rmse": 1e-4}),
            )
            .unwrap();
            j.append("job-1", Event::Succeeded, None, json!({"seconds": 12.5}))
                .unwrap();
            j.append("job-2", Event::Started, None, json!({})).unwrap();
            j.append(
                "job-2",
                Event::Stage,
                Some("validate"),
                json!({"pass": true}),
            )
            .unwrap();
            // dropped without a terminal record: the process "crashed"
        }
        let (j, marked) = Journal::open(&p).unwrap();
        assert_eq!(marked, vec!["job-2".to_string()]);
        let j1 = j.job("job-1").unwrap();
        assert_eq!(j1.state, Event::Succeeded);
        assert_eq!(j1.stages[0].0, "localize");
        assert_eq!(j1.inputs["program"], "door");
        let j2 = j.job("job-2").unwrap();
        assert_eq!(j2.state, Event::Interrupted);
        assert!(j.running().is_none());
        drop(j);
        // the interrupted record was written: a third open marks nothing
        let (j, marked) = Journal::open(&p).unwrap();
        assert!(marked.is_empty());
        assert_eq!(j.jobs().count(), 2);
    }

    #[test]
    fn torn_last_line_is_cut_and_corrupt_line_is_an_error() {
        let p = tmp("torn");
        {
            let (mut j, _) = Journal::open(&p).unwrap();
            j.append("a", Event::Started, None, json!({})).unwrap();
            j.append("a", Event::Failed, None, json!({"error": "x"}))
                .unwrap();
        }
        let good = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, format!("{good}{{\"seq\":3,\"time\":1.0,\"jo")).unwrap();
        let (mut j, _) = Journal::open(&p).unwrap();
        assert_eq!(j.job("a").unwrap().state, Event::Failed);
        j.append("b", Event::Started, None, json!({})).unwrap();
        drop(j);
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with(&good));
        assert_eq!(text.lines().count(), 3, "{text}");

        let lines: Vec<&str> = text.lines().collect();
        std::fs::write(&p, format!("{}\nnot json\n{}\n", lines[0], lines[2])).unwrap();
        let e = Journal::open(&p).err().unwrap().to_string();
        assert!(e.contains("journal.jsonl:2: not a journal record"), "{e}");
    }

    #[test]
    fn events_out_of_order_are_refused() {
        let p = tmp("order");
        let (mut j, _) = Journal::open(&p).unwrap();
        assert!(j.append("x", Event::Stage, Some("s"), json!({})).is_err());
        j.append("x", Event::Started, None, json!({})).unwrap();
        assert!(j.append("x", Event::Started, None, json!({})).is_err());
        j.append("x", Event::Aborted, None, json!({})).unwrap();
        assert!(j.append("x", Event::Succeeded, None, json!({})).is_err());
        // nothing refused reached the file
        drop(j);
        let (j, _) = Journal::open(&p).unwrap();
        assert_eq!(j.job("x").unwrap().state, Event::Aborted);
    }
}
