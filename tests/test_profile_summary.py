"""benchmarks.profile_summary: device kernel times summed by name from a perfetto trace."""

from benchmarks.profile_summary import device_op_times


def test_device_ops_summed_by_name_host_events_ignored():
    trace = {
        "traceEvents": [
            {"ph": "M", "name": "process_name", "pid": 1, "args": {"name": "/device:GPU:0"}},
            {"ph": "M", "name": "process_name", "pid": 2, "args": {"name": "/host:CPU"}},
            {"ph": "X", "pid": 1, "name": "fusion.1", "dur": 10.0},
            {"ph": "X", "pid": 1, "name": "fusion.1", "dur": 5.0},
            {"ph": "X", "pid": 1, "name": "conv.2", "dur": 2.5},
            {"ph": "X", "pid": 2, "name": "fusion.1", "dur": 100.0},
        ]
    }
    assert device_op_times(trace) == {"fusion.1": (15.0, 2), "conv.2": (2.5, 1)}
