fn main() {} // placeholder until the MPC bench lands
