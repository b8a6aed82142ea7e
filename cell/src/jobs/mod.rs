//! Jobs: capture → localize → transform program → validate → time → execute → monitor →
//! record, each journaled durably.

pub mod journal;

pub use journal::{Event, JobSummary, Journal, JournalError, Record};
