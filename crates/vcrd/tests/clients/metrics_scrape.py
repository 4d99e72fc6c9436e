"""An independent reader of the daemon's metrics page: Python's prometheus_client parses each
scrape of URL as OpenMetrics, every 20 ms, until the server goes away, and prints the samples
of the last page it read as JSON: {"name{label=value,...}": value}. Exits 1 if it never read
a page."""

import json
import sys
import time
import urllib.request

from prometheus_client.openmetrics.parser import text_string_to_metric_families

url = sys.argv[1]


def bound(le):
    """A bucket's bound as its shortest decimal (an encoder may print more digits)."""
    return le if le == "+Inf" else repr(float(le))


last = None
failures_after_success = 0
deadline = time.monotonic() + 120
while time.monotonic() < deadline:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            ctype = r.headers.get("Content-Type", "")
            text = r.read().decode("utf-8")
        samples = {}
        for family in text_string_to_metric_families(text):
            for s in family.samples:
                labels = ",".join(f"{k}={bound(v) if k == 'le' else v}" for k, v in sorted(s.labels.items()))
                samples[f"{s.name}{{{labels}}}"] = s.value
        samples["content_type"] = ctype
        last = samples
    except OSError:
        if last is not None:
            break
    time.sleep(0.02)
if last is None:
    sys.exit(1)
print(json.dumps(last))
