//! When the dashboard holds ports on the instance. Its subscribers keep the set's services open, so it lets
//! go as soon as the supervisor's heartbeat says the set is stopping (its shutdown then finds nothing of
//! the dashboard on the instance), and takes them again only when a supervisor answers after none did.
//! Pure: what the supervisor said in, whether to hold ports out.

/// What the latest status request came back with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Answered,
    /// Nothing lives on the instance, or nothing serves its control service.
    NoSupervisor,
    /// A timeout or a transport error: says nothing about whether the set is there.
    Failed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Follow {
    Open,
    /// Let go; `gone`: since then, no supervisor answered on the instance.
    Closed {
        gone: bool,
    },
}

impl Follow {
    /// Before the first answer.
    pub fn start() -> Self {
        Follow::Closed { gone: true }
    }

    pub fn status(self, s: Status) -> Self {
        match (self, s) {
            (Follow::Closed { gone: true }, Status::Answered) => Follow::Open,
            (_, Status::NoSupervisor) => Follow::Closed { gone: true },
            (f, _) => f,
        }
    }

    /// The supervisor's heartbeat said it is stopping the set (a shutdown, the safe state).
    pub fn supervisor_stopping(self) -> Self {
        Follow::Closed { gone: false }
    }

    pub fn holds_ports(self) -> bool {
        self == Follow::Open
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lets_go_on_a_shutdown_and_follows_the_next_set() {
        let f = Follow::start();
        assert!(!f.holds_ports());
        assert_eq!(f.status(Status::Failed), f, "a timeout is no answer");
        let f = f.status(Status::Answered);
        assert!(f.holds_ports());
        assert_eq!(
            f.status(Status::Failed),
            Follow::Open,
            "nor a reason to let go"
        );
        // The set stops: the dying supervisor still answers, which must not take the ports again.
        let f = f.supervisor_stopping();
        assert!(!f.holds_ports());
        let f = f.status(Status::Answered);
        assert!(!f.holds_ports());
        // Gone, then a new set.
        let f = f.status(Status::NoSupervisor);
        assert!(!f.status(Status::Failed).holds_ports());
        assert!(f.status(Status::Answered).holds_ports());
        // A supervisor killed without a word: the ports go when nothing answers.
        assert_eq!(
            Follow::Open.status(Status::NoSupervisor),
            Follow::Closed { gone: true }
        );
    }
}
