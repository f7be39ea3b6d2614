//! Which task a network or policy is trained for: one of the simulator's four, or a lab's own,
//! known only by its name and the instructions in its data.
//!
//! Training reads `DATA/NAME/human` (and `DATA/NAME/demos_id`), checkpoints store the name, and
//! the controller and the server check it; none of that needs a simulated scene. Only what runs
//! episodes (evaluation, the benchmark, the Diffusion Policy's noise-scale selection, the
//! simulator's exact object tracks) needs a [`TaskId`], and says so when a task has none.

use std::fmt;

use reset_sim::TaskId;

use crate::{PolicyError, Result};

/// The longest task name accepted (it names a directory and appears in reports).
const MAX_NAME_LEN: usize = 64;

/// A task's name, checked to be usable as a directory name, and the simulator's task of that
/// name if there is one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskName {
    name: String,
    sim: Option<TaskId>,
}

impl TaskName {
    /// `name` as a task: the simulator's task of that name, or a task of one's own when the
    /// name is 1–64 lowercase ASCII letters, digits, `_` or `-`, starting with a letter or digit.
    pub fn parse(name: &str) -> Result<Self> {
        if let Ok(id) = name.parse::<TaskId>() {
            return Ok(id.into());
        }
        let first_ok = name
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_lowercase() || c.is_ascii_digit());
        let rest_ok = name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-');
        if !(first_ok && rest_ok && name.len() <= MAX_NAME_LEN) {
            return Err(PolicyError::Config(format!(
                "task `{name}`: not one of the simulator's ({}) and not a name for a task of \
                 one's own (1–{MAX_NAME_LEN} lowercase letters, digits, `_` or `-`, starting \
                 with a letter or digit)",
                sim_names()
            )));
        }
        Ok(Self {
            name: name.to_string(),
            sim: None,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The simulator's task of this name (`None`: a task of one's own).
    pub fn sim(&self) -> Option<TaskId> {
        self.sim
    }

    /// The simulator's instructions for its task (`None`: a task of one's own, whose list is
    /// its data's).
    pub fn sim_instructions(&self) -> Option<Vec<String>> {
        self.sim.map(|id| {
            id.task()
                .instructions()
                .iter()
                .map(|t| t.to_string())
                .collect()
        })
    }

    /// The simulator's task, or an error saying that `what` needs one.
    pub fn require_sim(&self, what: &str) -> Result<TaskId> {
        self.sim.ok_or_else(|| {
            PolicyError::Config(format!(
                "task `{}` is not one of the simulator's ({}): {what} needs a simulated scene",
                self.name,
                sim_names()
            ))
        })
    }
}

impl From<TaskId> for TaskName {
    fn from(id: TaskId) -> Self {
        Self {
            name: id.name().to_string(),
            sim: Some(id),
        }
    }
}

impl fmt::Display for TaskName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

fn sim_names() -> String {
    TaskId::ALL.map(TaskId::name).join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_simulators_tasks_keep_their_id_and_other_names_are_a_labs_own() {
        let t = TaskName::parse("serve").unwrap();
        assert_eq!((t.name(), t.sim()), ("serve", Some(TaskId::Serve)));
        assert_eq!(TaskName::from(TaskId::Serve), t);
        let own = TaskName::parse("stack_cups-2").unwrap();
        assert_eq!((own.name(), own.sim()), ("stack_cups-2", None));
        assert!(own.require_sim("evaluation").is_err());
        assert_eq!(t.require_sim("evaluation").unwrap(), TaskId::Serve);
    }

    #[test]
    fn a_name_that_is_no_directory_name_is_refused_saying_what_a_name_is() {
        let long = "a".repeat(65);
        for bad in [
            "",
            "Cups",
            "../x",
            "a b",
            "-x",
            "_x",
            "a/b",
            "é",
            long.as_str(),
        ] {
            let e = TaskName::parse(bad).unwrap_err().to_string();
            assert!(e.contains("lowercase letters"), "{bad:?}: {e}");
            assert!(e.contains("carrot_bowl"), "{bad:?}: {e}");
        }
        assert!(TaskName::parse(&"a".repeat(64)).is_ok());
    }
}
