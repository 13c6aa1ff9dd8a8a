"""Streams: gaps, dropped samples and timestamp jitter, from what `transdex inspect` reports."""

from __future__ import annotations

from transdex.check.config import CheckConfig
from transdex.check.report import Finding
from transdex.inspection import StreamReport


def check_streams(reports: list[StreamReport], config: CheckConfig) -> list[Finding]:
    """Per stream: the fraction of samples lost in gaps and the jitter of its steps (in periods)."""
    findings = []
    for report in reports:
        expected = max(report.duration_s * report.nominal_rate_hz, 1.0) + 1
        dropped = report.dropped / expected
        jitter = report.jitter_s * report.nominal_rate_hz
        estimate = {"gaps": len(report.gaps), "jitter_periods": jitter, "rate_hz": report.rate_hz}
        flagged = dropped > config.max_dropped_fraction or jitter > config.max_jitter_periods
        findings.append(
            Finding(
                "streams",
                report.name,
                "dropped_fraction",
                dropped,
                config.max_dropped_fraction,
                flagged,
                estimate,
            )
        )
    return findings
