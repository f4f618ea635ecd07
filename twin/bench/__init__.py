"""Benchmarks behind `twin bench NAME`; each module has run(scenario, **options) -> dict."""
