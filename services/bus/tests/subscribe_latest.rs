//! `subscribe_latest` keeps the newest samples and counts what it dropped; `subscribe`
//! keeps them all. One real session (peer on loopback), its own samples delivered locally.

use std::time::Duration;

use wrenchflow_bus::{open_session, subscribe, subscribe_latest, ZenohArgs};

fn port() -> u16 {
    // Below the ephemeral range; spread by pid so parallel test runs do not collide.
    23000 + (std::process::id() % 1000) as u16 * 7 % 6000
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_latest_queue_drops_the_oldest_and_counts_them_while_a_blocking_one_keeps_all() {
    let session = open_session(&ZenohArgs::loopback(&[format!("tcp/127.0.0.1:{}", port())], &[])).await.unwrap();
    let key = "wf/latest/data".to_string();
    let latest = subscribe_latest(&session, key.clone(), 4).await.unwrap();
    let all = subscribe(&session, key.clone()).await.unwrap();
    // Nobody takes from either queue while the ten samples arrive.
    for seq in 1u8..=10 {
        session.put(key.clone(), vec![seq]).await.unwrap();
    }
    let take = |sub: &wrenchflow_bus::Subscription| {
        let mut v = Vec::new();
        while let Ok(Some(s)) = sub.try_recv() {
            v.push(s.payload().to_bytes()[0]);
        }
        v
    };
    let until = std::time::Instant::now() + Duration::from_secs(5);
    let mut kept = Vec::new();
    while kept.len() < 10 && std::time::Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(20)).await;
        kept.extend(take(&all));
    }
    assert_eq!(kept, (1..=10).collect::<Vec<u8>>(), "the blocking queue keeps every sample in order");
    assert_eq!(all.dropped(), 0);
    assert_eq!(take(&latest), vec![7, 8, 9, 10], "the newest four, in order");
    assert_eq!(latest.dropped(), 6);
    // Room again: the next one is kept and nothing more is dropped.
    session.put(key.clone(), vec![11u8]).await.unwrap();
    let mut next = Vec::new();
    while next.is_empty() && std::time::Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(20)).await;
        next = take(&latest);
    }
    assert_eq!((next, latest.dropped()), (vec![11], 6));
}
