fn main() -> std::process::ExitCode {
    northbench::cli::main()
}
