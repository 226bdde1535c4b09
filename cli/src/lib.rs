//! The Rascene user tool, `rascene`: status and control of a running `rascened`, recordings of
//! its services (record, replay, reprocess, info, recover; `proto/RECORDING.md`) and quick
//! pictures of its radio frames, and the live view for Foxglove (`viz`). MCAP, Foxglove and plotting live here only: the device daemon
//! links none of them.

pub mod quicklook;
pub mod recording;
pub mod viz;
