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
    resources:
        **job_resources("blazepose_onnx"),
    shell:
        "{params.python:q} {params.script:q} --out-dir {params.out_dir:q} > {log:q} 2>&1"


def onnx_models(dataset):
    """The ONNX models of a video dataset with backend `onnx`: keypoints.video.onnx's
    `landmark_model`/`detector_model` if given, else the converted BlazePose models."""
    given = (config["keypoints"].get("video") or {}).get("onnx") or {}
    if "landmark_model" in given:
        return {k: given[k] for k in ("landmark_model", "detector_model") if given.get(k)}
    return dict(BLAZEPOSE_ONNX)


def h36m_cameras_file(dataset):
    """The Human3.6M camera file: the dataset's `cameras`, else the bundled calibration."""
    return dataset.get("cameras") or os.path.join(workflow.basedir, "resources/h36m/cameras.json")


def h36m_camera_name(wc):
    """`<subject>/<camera id>`: the chunk's camera in the Human3.6M camera file."""
    return f"{wc.subject}/{chunk_row(wc)['camera']}"


def from_video(dataset):
    """Keypoints from a pose model on video: format video, or h36m with a `backend`."""
    if dataset.get("backend") == "precomputed":  # a detections file instead
        return False
    return dataset["format"] == "video" or (
        dataset["format"] == "h36m" and dataset.get("backend") in VIDEO_BACKENDS
    )


VIDEO_BACKENDS = ("blazepose", "onnx")


def keypoints_inputs(wc):
    """Motion capture: the chunk's ground truth (backend `simulated`; Human3.6M: and the camera
    file, the subject's real camera). Video: the video file (and its calibration file, if the
    dataset has one); Human3.6M with a `backend`: the take's video, the camera file and the
    ground truth (whose ground placement the camera follows)."""
    dataset = config["datasets"][wc.dataset]
    if dataset.get("backend") == "precomputed":
        return precomputed_inputs(wc)
    if from_video(dataset):
        if dataset["format"] == "h36m":
            inputs = {
                "video": chunk_row(wc)["video"],
                "calibration": h36m_cameras_file(dataset),
                "ingest": CHUNK_DIR.format(**wc) + "/ingest.h5",
            }
        else:
            inputs = {"video": chunk_row(wc)["path"]}
            if dataset.get("calibration"):
                inputs["calibration"] = dataset["calibration"]
        if dataset.get("backend") == "onnx":
            inputs |= onnx_models(wc.dataset)
        return inputs
    inputs = {"ingest": CHUNK_DIR.format(**wc) + "/ingest.h5"}
    if dataset["format"] == "h36m":  # the subject's real camera
        inputs["cameras"] = h36m_cameras_file(dataset)
    return inputs


def precomputed_inputs(wc):
    """Backend `precomputed` (docs/detections.md): the sequence's detections file, and for its
    frame-rate and length checks the chunk's ground truth (or, without one, the video)."""
    row = chunk_row(wc)
    inputs = {"detections": row["detections"]}
    if has_ground_truth(wc.dataset):
        inputs["ingest"] = CHUNK_DIR.format(**wc) + "/ingest.h5"
    else:
        inputs["video"] = row["path"]
    return inputs


def keypoints_options(wc):
    dataset = config["datasets"][wc.dataset]
    if dataset.get("backend") == "precomputed":  # no `keypoints` setting concerns a file
        row = chunk_row(wc)
        return {**chunk_meta(wc), "backend": "precomputed", "fps": config["fps"],
                "chunk_start": int(row["start"]), "chunk_stop": int(row["stop"]),
                "repair_flips": bool(config["keypoints"].get("repair_flips", True))}
    section = config["keypoints"]
    if not from_video(dataset):  # the dataset's own noise preset and overrides, if any
        section = dataset_keypoints_section(section, dataset)
    if not from_video(dataset):  # the video detectors' settings do not concern the simulator
        section = {k: v for k, v in section.items() if k != "video"}
    if from_video(dataset) and dataset.get("backend") == "onnx":
        video = dict(section.get("video") or {})
        video["onnx"] = {**(video.get("onnx") or {}), **onnx_models(wc.dataset)}
        section = {**section, "video": video}
    if dataset["format"] == "h36m" and not from_video(dataset):
        # the subject's real camera (in the ingest's frame) instead of the virtual placement
        camera = {"calibration": h36m_cameras_file(dataset), "name": h36m_camera_name(wc)}
        section = {**section, "camera": camera}
    options = {**chunk_meta(wc), "keypoints": section, "fps": config["fps"]}
    if dataset.get("backend") == "trajectory":  # trc: the TRC's own 3D points as detections
        options["backend"] = "trajectory"
    if from_video(dataset):
        row = chunk_row(wc)
        dataset_config = {k: dataset.get(k) for k in ("backend", "calibration", "focal_px")}
        camera = row["camera"]
        if dataset["format"] == "h36m":  # the subject's camera, in the ingest's frame
            dataset_config["calibration"] = h36m_cameras_file(dataset)
            dataset_config["ground_shift_from"] = CHUNK_DIR.format(**wc) + "/ingest.h5"
            camera = h36m_camera_name(wc)
        options |= {
            "format": "video",
            "dataset_config": dataset_config,
            "camera": camera,
            "chunk_start": int(row["start"]),
            "chunk_stop": int(row["stop"]),
        }
    return options


rule keypoints:
    """Per-frame 2D + 3D keypoints with confidences: backend `simulated` (a virtual camera, or
    Human3.6M's real one, and a monocular-detector noise model applied to the ground truth) for
    motion capture; `blazepose` or `onnx` (a pose model on the frames, left/right flips
    repaired) for video; `precomputed`: a detections file per sequence (docs/detections.md)."""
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
    group: "prep"
    resources:
        **chunk_resources(
            lambda wc: "keypoints_video" if from_video(config["datasets"][wc.dataset]) else "keypoints"
        ),
        group_slots=1,
    threads: 1
    script:
        "../../scripts/keypoints.py"
