//! Every key expression of the graph, defined once (docs/design.md, "Key expressions").

/// The key expressions of one robot's graph.
#[derive(Debug, Clone)]
pub struct Keys {
    robot: String,
}

impl Keys {
    pub fn new(robot: &str) -> Self {
        Keys { robot: robot.to_string() }
    }
    pub fn robot(&self) -> &str {
        &self.robot
    }
    fn k(&self, suffix: &str) -> String {
        format!("wf/{}/{}", self.robot, suffix)
    }
    pub fn joint_state(&self) -> String {
        self.k("joint_state")
    }
    pub fn truth(&self) -> String {
        self.k("truth")
    }
    pub fn model(&self) -> String {
        self.k("model")
    }
    pub fn ext_torque(&self, estimator_id: &str) -> String {
        self.k(&format!("ext_torque/{estimator_id}"))
    }
    /// All estimators' outputs.
    pub fn ext_torque_all(&self) -> String {
        self.k("ext_torque/*")
    }
    /// The active estimator's wrench.
    pub fn wrench(&self) -> String {
        self.k("wrench")
    }
    /// A shadow estimator's wrench.
    pub fn wrench_shadow(&self, estimator_id: &str) -> String {
        self.k(&format!("wrench/{estimator_id}"))
    }
    pub fn safety_state(&self) -> String {
        self.k("safety/state")
    }
    pub fn safety_stop(&self) -> String {
        self.k("safety/stop")
    }
    /// The drive bridge's orderly end (`SourceEnd`).
    pub fn source_end(&self) -> String {
        self.k("source/end")
    }
    /// The drive bridge's reports of its drive's faults (`SafetyEvent`, cause DRIVE_FAULT).
    pub fn drive_fault(&self) -> String {
        self.k("drive/fault")
    }
    pub fn safety_ack(&self) -> String {
        self.k("safety/ack")
    }
    pub fn safety_events(&self) -> String {
        self.k("safety/events")
    }
    /// Queryable of the safety monitor: `reset` with a reason as payload.
    pub fn safety_reset(&self) -> String {
        self.k("safety/reset")
    }
    pub fn cmd_joint(&self) -> String {
        self.k("cmd/joint")
    }
    /// Queryable of the wrench mapper: a query with an estimator id as payload makes that
    /// instance active (`wrenchflow swap`, the dashboard's swap button); the reply says
    /// from which sequence number on, or why it was refused. The mapper also publishes an
    /// `ActiveEstimator` on this key at start-up and at every swap / fail-over / loss.
    pub fn swap(&self) -> String {
        self.config("active_estimator")
    }
    pub fn config(&self, name: &str) -> String {
        self.k(&format!("config/{name}"))
    }
    pub fn status(&self, stage: &str, instance: &str) -> String {
        self.k(&format!("status/{stage}/{instance}"))
    }
    pub fn status_all(&self) -> String {
        self.k("status/**")
    }
    pub fn alive(&self, stage: &str, instance: &str) -> String {
        self.k(&format!("alive/{stage}/{instance}"))
    }
    pub fn alive_all(&self) -> String {
        self.k("alive/**")
    }
    /// Everything of this robot (the recorder's subscription).
    pub fn all(&self) -> String {
        self.k("**")
    }
}

/// A robot name or instance id is one chunk of a key expression: non-empty, without
/// `/` or Zenoh's wildcard and selector characters.
pub fn check_name(s: &str) -> Result<(), String> {
    if s.is_empty() || s.contains(['/', '*', '$', '?', '#']) {
        return Err(format!("{s:?} must be non-empty, without '/', '*', '$', '?' or '#'"));
    }
    Ok(())
}

/// Stage names, used in liveliness tokens, status keys and trace stamps.
pub mod stage {
    pub const DRIVE_BRIDGE: &str = "drive-bridge";
    pub const DYNAMICS: &str = "dynamics";
    pub const ESTIMATOR: &str = "estimator";
    pub const WRENCH_MAPPER: &str = "wrench-mapper";
    pub const SAFETY_MONITOR: &str = "safety-monitor";
    pub const FORCE_CONTROLLER: &str = "force-controller";
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn keys_follow_the_design() {
        let k = Keys::new("ur5");
        assert_eq!(k.joint_state(), "wf/ur5/joint_state");
        assert_eq!(k.ext_torque("m1"), "wf/ur5/ext_torque/m1");
        assert_eq!(k.wrench_shadow("m1"), "wf/ur5/wrench/m1");
        assert_eq!(k.alive(stage::ESTIMATOR, "m1"), "wf/ur5/alive/estimator/m1");
        assert_eq!(k.all(), "wf/ur5/**");
    }
}

/// The protobuf message carried on a key expression of the graph, by its suffix after
/// `wf/{robot}/` — how the recorder labels MCAP channels without decoding them.
pub fn schema_for_key(key: &str) -> Option<&'static str> {
    let mut parts = key.splitn(3, '/');
    let (Some("wf"), Some(_robot), Some(rest)) = (parts.next(), parts.next(), parts.next()) else {
        return None;
    };
    let head = rest.split('/').next().unwrap_or("");
    Some(match (head, rest) {
        (_, "joint_state") => "wrenchflow.v1.JointState",
        (_, "truth") => "wrenchflow.v1.Truth",
        (_, "model") => "wrenchflow.v1.ModelSample",
        ("ext_torque", _) => "wrenchflow.v1.ExternalTorque",
        ("wrench", _) => "wrenchflow.v1.Wrench",
        (_, "safety/state") => "wrenchflow.v1.SafetyState",
        (_, "safety/stop") => "wrenchflow.v1.StopCommand",
        (_, "safety/ack") => "wrenchflow.v1.StopAck",
        (_, "source/end") => "wrenchflow.v1.SourceEnd",
        (_, "drive/fault") => "wrenchflow.v1.SafetyEvent",
        (_, "safety/events") => "wrenchflow.v1.SafetyState",
        (_, "cmd/joint") => "wrenchflow.v1.JointCommand",
        ("status", _) => "wrenchflow.v1.Status",
        (_, "config/active_estimator") => "wrenchflow.v1.ActiveEstimator",
        _ => return None,
    })
}

#[cfg(test)]
mod schema_tests {
    use super::*;
    #[test]
    fn every_data_key_has_a_schema() {
        let k = Keys::new("r");
        assert_eq!(schema_for_key(&k.joint_state()), Some("wrenchflow.v1.JointState"));
        assert_eq!(schema_for_key(&k.wrench_shadow("x")), Some("wrenchflow.v1.Wrench"));
        assert_eq!(schema_for_key(&k.ext_torque("x")), Some("wrenchflow.v1.ExternalTorque"));
        assert_eq!(schema_for_key(&k.status("dynamics", "main")), Some("wrenchflow.v1.Status"));
        assert_eq!(schema_for_key(&k.swap()), Some("wrenchflow.v1.ActiveEstimator"));
        assert_eq!(schema_for_key(&k.source_end()), Some("wrenchflow.v1.SourceEnd"));
        assert_eq!(schema_for_key(&k.drive_fault()), Some("wrenchflow.v1.SafetyEvent"));
        assert_eq!(schema_for_key("other/x"), None);
    }
}
