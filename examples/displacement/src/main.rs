//! The example controller's executable: `supervisor run --controller
//! target/release/displacement-controller` starts it for every agent.

fn main() -> std::process::ExitCode {
    agent::serve(displacement_controller::Displacement::default())
}
