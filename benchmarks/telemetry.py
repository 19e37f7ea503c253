"""Cost of Zenoh publishing to the control loop: caller-side µs per publish() of a control record at 250 Hz,
and what arrived at a subscriber (gcs_scripts.telemetry.bench_publish hosts its own loopback router)."""

from gcs_scripts.telemetry import bench_publish


def main() -> None:
    r = bench_publish(n=2500, rate_hz=250.0)
    print(f"telemetry_publish_median: {r['publish_median_us']:.1f} us")
    print(f"telemetry_publish_p99: {r['publish_p99_us']:.1f} us")
    print(f"telemetry_json_encode_median: {r['json_median_us']:.1f} us")
    print(f"telemetry_delivered: {r['delivered']} of {r['sent']} records")


if __name__ == "__main__":
    main()
