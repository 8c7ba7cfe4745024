pub mod check;
pub mod convert_checkpoint;
pub mod eval;
pub mod forward;
pub mod image;
pub mod reconstruct;
pub mod train;
pub mod train_svr;
