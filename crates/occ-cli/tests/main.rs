//! The integration tests of occ-cli, one target (one link) with a module per topic.

mod broken_pipe;
mod corruptions;
mod eval_record;
mod kill_resume;
mod view;
