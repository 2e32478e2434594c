fn main() -> std::process::ExitCode {
    rowpilot_agent::cli::main()
}
