pub mod model;
pub mod device;
