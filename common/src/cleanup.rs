//! Removing what dead processes left (`scripts/gaze clean`): a process killed with its tree (a soak, a test,
//! a demo cut short) leaves its iceoryx2 node, its services and their segments, under an instance name
//! that nothing may ever reuse to clean them up.
//!
//! Dead nodes go through iceoryx2's own cleanup. The instance's other files are removed only when no node
//! of it lives, and a segment in /dev/shm only when no process holds it open or maps it: a set of this user
//! that runs with another runtime directory (another `XDG_RUNTIME_DIR`) has its nodes in another root, but
//! its segments are in use. A process creating the first node of an instance while `clean` runs can lose
//! the node's files in the root: do not clean an instance that is being started.

use crate::bus::{BusError, Instance, Ipc, SHM_DIR, has_node_dir, leftover_resources, user_prefix};
use crate::runtime_dir;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// What `clean` did to one instance.
#[derive(Debug, Default)]
pub struct Cleaned {
    pub instance: String,
    /// Nodes that live or may live (iceoryx2 cannot tell: not readable, or half made): while there is one,
    /// nothing but dead nodes' resources is removed.
    pub live_nodes: usize,
    /// Dead nodes whose resources iceoryx2 removed.
    pub dead_nodes: usize,
    /// Dead nodes iceoryx2 could not clean up, with why.
    pub failed_nodes: Vec<String>,
    /// The instance's files removed after that.
    pub removed: Vec<PathBuf>,
    /// Files left although no node lives, with why (in use by a process, not removable).
    pub kept: Vec<(PathBuf, String)>,
}

impl std::fmt::Display for Cleaned {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "instance {}: resources of {} dead nodes removed",
            self.instance, self.dead_nodes
        )?;
        if self.live_nodes > 0 {
            write!(
                f,
                "; {} nodes live, so nothing else was touched",
                self.live_nodes
            )?;
        } else {
            write!(f, ", {} files removed", self.removed.len())?;
        }
        for why in &self.failed_nodes {
            write!(
                f,
                "\n  a dead node iceoryx2 could not clean up (killed while it was made?): {why}"
            )?;
        }
        for (path, why) in &self.kept {
            write!(f, "\n  kept {}: {why}", path.display())?;
        }
        Ok(())
    }
}

/// Removes the resources of the instance's dead nodes, then, if none of its nodes lives, every file of the
/// instance that no process uses.
pub fn clean(instance: &Instance) -> Result<Cleaned, BusError> {
    let cfg = instance.iceoryx_config()?;
    let mut done = Cleaned {
        instance: instance.name().to_string(),
        ..Cleaned::default()
    };
    if has_node_dir(&cfg) {
        Node::<Ipc>::list(&cfg, |state| {
            match state {
                NodeState::Dead(view) => {
                    let id = format!("{:?}", view.id());
                    match view.try_remove_stale_resources() {
                        Ok(()) => done.dead_nodes += 1,
                        Err(e) => done.failed_nodes.push(format!("{id}: {e:?}")),
                    }
                }
                // Half made or half removed: alive while its process is (a node being made), else dead,
                // and its files go with the instance's below.
                NodeState::Undefined(id) if !process_exists(&id) => {}
                NodeState::Alive(_) | NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                    done.live_nodes += 1
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| BusError::Iceoryx {
            what: "list nodes",
            service: instance.name().to_string(),
            detail: format!("{e:?}"),
        })?;
    }
    if done.live_nodes > 0 {
        return Ok(done);
    }
    // Listed before the processes are looked at: a segment made after the look is not in the list.
    let files = leftover_resources(instance);
    let in_use = shm_files_in_use();
    for path in files {
        if let Some(pid) = in_use.get(&path) {
            done.kept.push((path, format!("in use by pid {pid}")));
            continue;
        }
        match std::fs::remove_file(&path) {
            Ok(()) => {
                remove_empty_node_dir(&path);
                done.removed.push(path);
            }
            Err(e) => done.kept.push((path, e.to_string())),
        }
    }
    Ok(done)
}

/// Every instance of this user with a file in /dev/shm or the iceoryx2 root (`clean --all`).
pub fn instances() -> Vec<Instance> {
    let prefix = user_prefix();
    let mut names = BTreeSet::new();
    let mut stack = vec![PathBuf::from(SHM_DIR), runtime_dir::iceoryx2_root()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if dir != Path::new(SHM_DIR) && e.file_type().is_ok_and(|t| t.is_dir()) {
                stack.push(e.path());
            } else if let Some((instance, _)) = name
                .strip_prefix(&prefix)
                .and_then(|rest| rest.split_once('.'))
            {
                names.insert(instance.to_string());
            }
        }
    }
    names
        .into_iter()
        .filter_map(|n| Instance::new(&n).ok())
        .collect()
}

/// The files in /dev/shm that a process holds open or maps, with one such process (from `/proc/<pid>/fd`
/// and `/proc/<pid>/maps`; only the processes this one may inspect: its user's, or all for root). iceoryx2
/// keeps a segment's descriptor open from its creation on, so a segment being made is in use too.
fn shm_files_in_use() -> std::collections::HashMap<PathBuf, u32> {
    let mut used = std::collections::HashMap::new();
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return used;
    };
    for p in procs.flatten() {
        let Some(pid) = p.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        if let Ok(fds) = std::fs::read_dir(p.path().join("fd")) {
            for fd in fds.flatten() {
                if let Ok(target) = std::fs::read_link(fd.path())
                    && target.starts_with(SHM_DIR)
                {
                    used.entry(target).or_insert(pid);
                }
            }
        }
        if let Ok(maps) = std::fs::read_to_string(p.path().join("maps")) {
            for line in maps.lines() {
                if let Some(at) = line.find(SHM_DIR) {
                    let path = line[at..].trim_end_matches(" (deleted)");
                    used.entry(PathBuf::from(path)).or_insert(pid);
                }
            }
        }
    }
    used
}

/// Whether the process that made node `id` runs (a new process with its pid counts too).
fn process_exists(id: &iceoryx2::identifiers::UniqueNodeId) -> bool {
    id.pid::<Ipc>()
        .is_ok_and(|pid| Path::new(&format!("/proc/{}", pid.value())).exists())
}

/// A dead node's directory (`<root>/nodes/<id>/`) once its last file is gone.
fn remove_empty_node_dir(file: &Path) {
    let nodes = runtime_dir::iceoryx2_root().join("nodes");
    if let Some(dir) = file
        .parent()
        .filter(|d| d.parent() == Some(nodes.as_path()))
    {
        // Fails, and is meant to, while the directory still holds a file.
        let _ = std::fs::remove_dir(dir);
    }
}
