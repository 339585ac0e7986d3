BLAZEPOSE_ONNX = {
    "detector_model": R + "/models/pose_detection.onnx",
    "landmark_model": R + "/models/pose_landmark_full.onnx",
}


rule blazepose_onnx:
    """BlazePose's detector and full landmark model, converted from the .tflite files inside
    the mediapipe wheel to ONNX by our converter (docs/pose-models.md), for backend `onnx`."""
    output:
        **BLAZEPOSE_ONNX,
    log:
        R + "/logs/models/blazepose_onnx.log",
    params:
        python=sys.executable,
        script=os.path.join(workflow.basedir, "scripts", "convert_blazepose_onnx.py"),
        out_dir=R + "/models",
    shell:
        "{params.python:q} {params.script:q} --out-dir {params.out_dir:q} > {log:q} 2>&1"


def onnx_models(dataset):
    """The ONNX models of a video dataset with backend `onnx`: keypoints.video.onnx's
    `landmark_model`/`detector_model` if given, else the converted BlazePose models."""
    given = (config["keypoints"].get("video") or {}).get("onnx") or {}
    if "landmark_model" in given:
        return {k: given[k] for k in ("landmark_model", "detector_model") if given.get(k)}
    return dict(BLAZEPOSE_ONNX)


def keypoints_inputs(wc):
    """Motion capture: the chunk's ground truth (backend `simulated`). Video: the video file
    (and its calibration file, if the dataset has one)."""
    dataset = config["datasets"][wc.dataset]
    if dataset["format"] == "video":
        inputs = {"video": chunk_row(wc)["path"]}
        if dataset.get("calibration"):
            inputs["calibration"] = dataset["calibration"]
        if dataset.get("backend") == "onnx":
            inputs |= onnx_models(wc.dataset)
        return inputs
    return {"ingest": CHUNK_DIR.format(**wc) + "/ingest.h5"}


def keypoints_options(wc):
    dataset = config["datasets"][wc.dataset]
    section = config["keypoints"]
    if dataset["format"] != "video":  # the video detectors' settings do not concern the simulator
        section = {k: v for k, v in section.items() if k != "video"}
    if dataset["format"] == "video" and dataset.get("backend") == "onnx":
        video = dict(section.get("video") or {})
        video["onnx"] = {**(video.get("onnx") or {}), **onnx_models(wc.dataset)}
        section = {**section, "video": video}
    options = {**chunk_meta(wc), "keypoints": section, "fps": config["fps"]}
    if dataset["format"] == "video":
        row = chunk_row(wc)
        options |= {
            "format": "video",
            "dataset_config": {k: dataset.get(k) for k in ("backend", "calibration", "focal_px")},
            "camera": row["camera"],
            "chunk_start": int(row["start"]),
            "chunk_stop": int(row["stop"]),
        }
    return options


rule keypoints:
    """Per-frame 2D + 3D keypoints with confidences: backend `simulated` (a virtual camera and a
    monocular-detector noise model applied to the ground truth) for motion capture; `blazepose`
    or `onnx` (a pose model on the frames, left/right flips repaired) for video."""
    input:
        unpack(keypoints_inputs),
    output:
        CHUNK_DIR + "/keypoints.h5",
    log:
        LOG_DIR + "/keypoints.log",
    benchmark:
        BENCH_DIR + "/keypoints.tsv"
    params:
        options=keypoints_options,
    threads: 1
    script:
        "../../scripts/keypoints.py"
