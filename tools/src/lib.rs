#![forbid(unsafe_code)]
//! The `armada` command-line tool: argument parsing and the commands.

pub mod cli;
pub mod command;
pub mod report;
