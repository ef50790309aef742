"""Names vulture cannot see used (`make lint` runs ``vulture sard sitl benchmarks tests
vulture_whitelist.py``). Each group says who uses them; anything else vulture reports is dead.

Not imported by anything: vulture reads it as code in which these names are used.
"""
# ruff: noqa
# mypy: ignore-errors

_ = object()

# Context-manager and signal-handler parameters, fixed by the protocol.
et, tb, exc_type, signum  # __exit__ / __aexit__ (type, value, traceback); signal handlers

# pydantic: the model settings and the validators it calls by decorator.
model_config, model_post_init
_._focal_pairs, _._plausible_distortion, _._ascii_fourcc, _._provider_names, _._tiling_form
_._known_scheme, _._loopback, _._n_of_m, _._mask_polygons, _._at_most_1_hz, _._mavsdk_url
_._interface, _._tls  # [tak]
optionxform  # ConfigParser: pytak's keys keep their case (sard.integrations.tak)
_._topic_safe  # [mqtt] vehicle_id

# Dataclass fields read through dataclasses.asdict (JSON output, health, /metrics).
run_ms_median, run_ms_p90, detect_ms_median, detect_ms_p90, overhead_ms_median, overhead_pct
map50_95_small, map50_95_medium, recall_small, recall_medium
since_change_s, peer_changes, oversized

# Attributes other libraries read: onnxruntime SessionOptions, faster-coco-eval params, tqdm,
# onnx ModelProto, pymavlink's parser and message header.
_.intra_op_num_threads, _.inter_op_num_threads, _.execution_mode, _.graph_optimization_level
_.log_severity_level, _.enable_profiling, _.profile_file_prefix, _.maxDets, _.iouThrs
_.monitor_interval, _.ir_version, _.robust_parsing, _.srcComponent
_.secret_key, _.link_id, _.sign_outgoing  # pymavlink signing state (tests/test_seqloss.py)
_.ContentType, _.UserProperty  # paho's MQTT v5 PUBLISH properties (sard.mqtt.publisher)

# Methods other libraries call: ORT's CalibrationDataReader, prometheus Collector, asyncio's
# DatagramProtocol.
_.get_next, _.rewind, _.describe, _.datagram_received, _.error_received

# pytest: hooks, autouse fixtures and module marks, found by name.
pytestmark, pytest_plugins, pytest_collection_modifyitems, pytest_runtest_logreport
_reset_logging, _no_leaked_threads_or_sockets, _loop_guard, no_model_configured, fresh_machine
_restore_logging, _no_secret

# sard.health.metrics.LINK_COUNTERS: LinkCounters fields read by name (getattr)
_.unsent
