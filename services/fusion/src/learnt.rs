//! The file in which gaze-fusion keeps what `best` has learnt of the robot (`Learnt`), so that a fusion the
//! supervisor restarts after a crash goes on from it rather than relearning the gyro bias under motion.
//! Written once a second, whole (a temporary file renamed over it); read once at start, and only if it is
//! recent: an older one may be of another power-up of the sensor, whose turn-on bias differs.

use crate::Learnt;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// A file older than this is not taken over (a restart after a crash reads one at most a second old).
pub const MAX_AGE: Duration = Duration::from_secs(60);

#[derive(Debug, thiserror::Error)]
pub enum LearntError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a learnt state: {detail}")]
    Format { path: PathBuf, detail: String },
}

/// The learnt state in `path` if there is one written within `max_age` of `now`; `None` if there is none
/// or it is older.
pub fn read(
    path: &Path,
    now: SystemTime,
    max_age: Duration,
) -> Result<Option<Learnt>, LearntError> {
    let io = |source| LearntError::Io {
        path: path.to_path_buf(),
        source,
    };
    let modified = match std::fs::metadata(path) {
        Ok(m) => m.modified().map_err(io)?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(e)),
    };
    if now.duration_since(modified).unwrap_or_default() > max_age {
        return Ok(None);
    }
    let text = std::fs::read_to_string(path).map_err(io)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| LearntError::Format {
            path: path.to_path_buf(),
            detail: e.to_string(),
        })
}

/// Writes `l` to `path` whole: a reader finds the old file or the new one, never a part.
pub fn write(path: &Path, l: &Learnt) -> Result<(), LearntError> {
    let io = |source| LearntError::Io {
        path: path.to_path_buf(),
        source,
    };
    let text = serde_json::to_string(l).expect("a Learnt serializes");
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, text).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Writes the learnt state from a thread of its own: a write and rename can wait milliseconds on the file
/// system (a journal commit), which the control loop's thread must not.
pub struct Writer {
    to_thread: std::sync::mpsc::SyncSender<Learnt>,
}

impl Writer {
    pub fn start(path: PathBuf) -> std::io::Result<Self> {
        let (to_thread, from_loop) = std::sync::mpsc::sync_channel::<Learnt>(1);
        std::thread::Builder::new()
            .name("learnt".into())
            .spawn(move || {
                for l in from_loop {
                    if let Err(e) = write(&path, &l) {
                        tracing::warn!("{e}");
                    }
                }
            })?;
        Ok(Self { to_thread })
    }

    /// Hands `l` over without waiting: if the last one is still being written, this one is skipped (the
    /// next comes a second later).
    pub fn offer(&self, l: Learnt) {
        let _ = self.to_thread.try_send(l);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("gaze-learnt-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d.join("fusion-learnt.json")
    }

    const L: Learnt = Learnt {
        gyro_bias: [0.001, -0.002, 0.003],
        calibration: [[0.0, 0.004, -0.001], [0.0, -0.002, 0.0]],
    };

    #[test]
    fn a_recent_file_is_read_back_an_old_or_missing_one_is_none() {
        let path = scratch("age");
        let now = SystemTime::now();
        assert!(read(&path, now, MAX_AGE).unwrap().is_none(), "no file yet");
        write(&path, &L).unwrap();
        assert_eq!(read(&path, now, MAX_AGE).unwrap(), Some(L));
        let later = now + MAX_AGE + Duration::from_secs(5);
        assert!(read(&path, later, MAX_AGE).unwrap().is_none(), "too old");
        assert!(
            !path.with_extension("json.tmp").exists(),
            "the temporary file is renamed"
        );
    }

    #[test]
    fn a_malformed_file_is_an_error_that_names_it() {
        let path = scratch("bad");
        std::fs::write(&path, "{\"gyro_bias\": [1, 2]}").unwrap();
        let e = read(&path, SystemTime::now(), MAX_AGE)
            .unwrap_err()
            .to_string();
        assert!(e.contains(path.to_str().unwrap()), "{e}");
    }

    #[test]
    fn the_writer_thread_writes_what_it_is_offered() {
        let path = scratch("writer");
        let w = Writer::start(path.clone()).unwrap();
        w.offer(L);
        let start = std::time::Instant::now();
        while read(&path, SystemTime::now(), MAX_AGE).ok().flatten() != Some(L) {
            assert!(start.elapsed() < Duration::from_secs(30), "never written");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}
