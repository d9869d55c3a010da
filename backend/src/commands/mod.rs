//! One module per subcommand that does more than hand over to another
//! module (`cadet serve` is [`crate::server::run`], `cadet frames synth`
//! [`crate::frames::synth::synth`]).

pub mod audit;
pub mod bench;
pub mod frames;
