//! Watching a running graph from outside it: [`monitor::Watch`] (the live state every view
//! is built on), [`monitor::Feed`] (the few streams a view needs, merged), the text and
//! JSON monitor, and the web dashboard (`dashboard` feature). None of it is on the
//! control path: a view only subscribes, and swaps through the mapper's query.

#[cfg(feature = "dashboard")]
pub mod dashboard;
pub mod monitor;
