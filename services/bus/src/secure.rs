//! Who may say what on a secure graph: the identities `wrenchflow certs init` issues, the
//! Zenoh configuration file of each (mutual TLS), and the hub's access control, default
//! deny. The ACL filters what each identity may *say* (put, declare, query, answer) where
//! its link enters the hub; every authenticated identity may *hear* the whole graph — the
//! data are not secret, the commands are. docs/security.md has the threat model.

use serde_json::{json, Value};
use wrenchflow_core::keys::stage;

/// The identities, as certificate common names.
pub const HUB: &str = "hub";
pub const OPERATOR: &str = "operator";
pub const MONITOR: &str = "monitor";
pub const IDENTITIES: [&str; 9] = [
    stage::DRIVE_BRIDGE,
    stage::DYNAMICS,
    stage::ESTIMATOR,
    stage::WRENCH_MAPPER,
    stage::SAFETY_MONITOR,
    stage::FORCE_CONTROLLER,
    HUB,
    OPERATOR,
    MONITOR,
];

/// The hub's listening endpoint when none is given (`up --secure`).
pub const DEFAULT_HUB: &str = "tls/127.0.0.1:17447";

/// What one identity may say, as key suffixes under `wf/<robot>/`.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Grant {
    /// Samples it may put.
    pub puts: Vec<&'static str>,
    /// Queryables it may declare and answer.
    pub answers: Vec<&'static str>,
    /// What it may query.
    pub queries: Vec<&'static str>,
    /// The stage whose liveliness token and status it owns.
    pub stage: Option<&'static str>,
    /// Other liveliness tokens it may declare (suffixes under `wf/<robot>/alive/`).
    pub alive: Vec<&'static str>,
}

/// The least each identity needs (a stage's own status and token come with `stage`).
pub fn grant(identity: &str) -> Option<Grant> {
    let g = |puts: &[&'static str], answers: &[&'static str], stage: &'static str| Grant {
        puts: puts.to_vec(),
        answers: answers.to_vec(),
        stage: Some(stage),
        ..Default::default()
    };
    Some(match identity {
        stage::DRIVE_BRIDGE => g(&["joint_state", "truth", "safety/ack", "source/end", "drive/fault"], &[], stage::DRIVE_BRIDGE),
        stage::DYNAMICS => g(&["model"], &[], stage::DYNAMICS),
        stage::ESTIMATOR => g(&["ext_torque/*"], &[], stage::ESTIMATOR),
        stage::WRENCH_MAPPER => g(&["wrench", "wrench/*", "config/active_estimator"], &["config/active_estimator"], stage::WRENCH_MAPPER),
        stage::SAFETY_MONITOR => g(&["safety/state", "safety/stop", "safety/events"], &["safety/reset"], stage::SAFETY_MONITOR),
        stage::FORCE_CONTROLLER => g(&["cmd/joint"], &[], stage::FORCE_CONTROLLER),
        OPERATOR => Grant { queries: vec!["safety/reset", "config/active_estimator"], ..Default::default() },
        // A recorder announces itself so a source can wait for it; no stage's liveness
        // depends on that token.
        MONITOR => Grant { alive: vec!["recorder/**"], ..Default::default() },
        // The launcher's session is the hub itself, which its own ACL does not filter;
        // the certificate also lets another router join as the hub.
        HUB => Grant { puts: vec!["**"], answers: vec!["**"], queries: vec!["**"], stage: None, alive: vec!["**"] },
        _ => return None,
    })
}

fn keys(suffixes: &[&str]) -> Vec<String> {
    suffixes.iter().map(|s| format!("wf/*/{s}")).collect()
}

fn rule(id: &str, messages: &[&str], flow: &str, key_exprs: Vec<String>) -> Value {
    json!({ "id": id, "messages": messages, "flows": [flow], "key_exprs": key_exprs, "permission": "allow" })
}

/// The hub's `access_control` section: default deny; everyone authenticated hears the
/// graph, subscribes, reads status and liveliness; each identity says only its grant.
pub fn access_control() -> Value {
    let mut rules = vec![
        rule(
            "hear",
            &[
                "put",
                "delete",
                "declare_subscriber",
                "declare_queryable",
                "query",
                "reply",
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            "egress",
            vec!["wf/**".into()],
        ),
        rule("subscribe", &["declare_subscriber"], "ingress", vec!["wf/**".into()]),
        rule("liveliness", &["declare_liveliness_subscriber", "liveliness_query"], "ingress", keys(&["alive/**"])),
        rule("status", &["query"], "ingress", keys(&["status/**"])),
    ];
    let mut subjects = vec![];
    let mut policies = vec![];
    for id in IDENTITIES {
        let g = grant(id).expect("every identity has a grant");
        subjects.push(json!({ "id": id, "cert_common_names": [id] }));
        let mut mine = vec!["hear".to_string(), "subscribe".into(), "liveliness".into(), "status".into()];
        let mut add = |name: String, messages: &[&str], key_exprs: Vec<String>| {
            if !key_exprs.is_empty() {
                rules.push(rule(&name, messages, "ingress", key_exprs));
                mine.push(name);
            }
        };
        let mut puts = keys(&g.puts);
        let mut answers = keys(&g.answers);
        let mut alive: Vec<String> = g.alive.iter().map(|a| format!("wf/*/alive/{a}")).collect();
        if let Some(s) = g.stage {
            puts.push(format!("wf/*/status/{s}/**"));
            answers.push(format!("wf/*/status/{s}/**"));
            alive.push(format!("wf/*/alive/{s}/**"));
        }
        add(format!("{id}-alive"), &["liveliness_token"], alive);
        add(format!("{id}-puts"), &["put", "delete"], puts);
        add(format!("{id}-answers"), &["declare_queryable", "reply"], answers);
        add(format!("{id}-queries"), &["query"], keys(&g.queries));
        policies.push(json!({ "id": id, "rules": mine, "subjects": [id] }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// Where an identity's files are, as the process that uses them sees the directory.
pub struct Files {
    pub dir: String,
}

impl Files {
    pub fn ca(&self) -> String {
        format!("{}/ca.pem", self.dir)
    }
    pub fn cert(&self, id: &str) -> String {
        format!("{}/{id}.pem", self.dir)
    }
    pub fn key(&self, id: &str) -> String {
        format!("{}/{id}-key.pem", self.dir)
    }
}

/// A client identity's Zenoh configuration: a client of the hub over mutual TLS.
pub fn client_config(files: &Files, id: &str, connect: &[String]) -> Value {
    json!({
        "mode": "client",
        "connect": { "endpoints": connect },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": {
            "root_ca_certificate": files.ca(),
            "connect_certificate": files.cert(id),
            "connect_private_key": files.key(id),
            "enable_mtls": true,
        } } },
    })
}

/// The hub's configuration: a router on `listen` that admits only certificates of the
/// project's CA and enforces [`access_control`]. Stages are clients of it, never peers of
/// each other, so no message reaches a stage without passing the ACL.
pub fn hub_config(files: &Files, listen: &[String]) -> Value {
    json!({
        "mode": "router",
        "listen": { "endpoints": listen },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "transport": { "link": { "tls": {
            "root_ca_certificate": files.ca(),
            "listen_certificate": files.cert(HUB),
            "listen_private_key": files.key(HUB),
            "enable_mtls": true,
        } } },
        "access_control": access_control(),
        "qos": { "network": serde_json::from_str::<Value>(crate::HUB_EGRESS_DROP).expect("HUB_EGRESS_DROP is JSON") },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_identity_has_a_policy_and_the_config_parses() {
        let files = Files { dir: "/certs".into() };
        let hub = hub_config(&files, &[DEFAULT_HUB.into()]);
        let c = zenoh::Config::from_json5(&hub.to_string()).expect("the hub's config parses");
        drop(c);
        for id in IDENTITIES {
            let v = client_config(&files, id, &[DEFAULT_HUB.into()]);
            zenoh::Config::from_json5(&v.to_string()).expect("a client config parses");
        }
        let acl = access_control();
        let policies = acl["policies"].as_array().unwrap();
        assert_eq!(policies.len(), IDENTITIES.len());
        let rule_ids: Vec<&str> = acl["rules"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
        for p in policies {
            for r in p["rules"].as_array().unwrap() {
                assert!(rule_ids.contains(&r.as_str().unwrap()), "policy names a missing rule {r}");
            }
        }
    }

    #[test]
    fn the_monitor_says_nothing_that_moves_or_clears() {
        let g = grant(MONITOR).unwrap();
        assert!(g.puts.is_empty() && g.answers.is_empty() && g.queries.is_empty());
        assert!(g.alive.iter().all(|a| a.starts_with("recorder/")), "the monitor may announce only a recorder");
        // Only the force controller puts joint commands; only the operator queries reset.
        for id in IDENTITIES {
            let g = grant(id).unwrap();
            if id != stage::FORCE_CONTROLLER && id != HUB {
                assert!(!g.puts.contains(&"cmd/joint"), "{id} may command the arm");
            }
            if id != OPERATOR && id != HUB {
                assert!(!g.queries.contains(&"safety/reset"), "{id} may reset a stop");
            }
        }
        assert!(grant("stranger").is_none());
    }
}
