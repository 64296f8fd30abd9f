fn main() -> std::process::ExitCode {
    rssi_locator::cli::main()
}
