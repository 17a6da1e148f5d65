"""List LIDAR_TOP keyframes through the official nuscenes-devkit API and write them as JSON.

Run by the devkit's own interpreter (it pins numpy < 2), never imported by placecell:

    $PLACECELL_DEVKIT_PYTHON tests/devkit_dump.py DATAROOT VERSION[,VERSION...] OUT.json

OUT.json maps each version to a list of {token, scene, log, logfile, location, timestamp,
translation, rotation, yaw, path}, built as a devkit user would: sample → data['LIDAR_TOP'] →
sample_data → ego_pose; sample → scene → log → location; get_sample_data_path.
"""

import json
import os
import sys


def dump(dataroot: str, version: str) -> list:
    from nuscenes.eval.common.utils import quaternion_yaw
    from nuscenes.nuscenes import NuScenes
    from pyquaternion import Quaternion

    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    out = []
    for sample in nusc.sample:
        sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        scene = nusc.get("scene", sample["scene_token"])
        log = nusc.get("log", scene["log_token"])
        out.append(
            {
                "token": sd["token"],
                "scene": scene["name"],
                "log": log["token"],
                "logfile": log["logfile"],
                "location": log["location"],
                "timestamp": sd["timestamp"],
                "translation": pose["translation"],
                "rotation": pose["rotation"],
                "yaw": float(quaternion_yaw(Quaternion(pose["rotation"]))),
                "path": nusc.get_sample_data_path(sd["token"]),
            }
        )
    return out


def main() -> None:
    dataroot, versions, out_path = sys.argv[1], sys.argv[2].split(","), sys.argv[3]
    result = {v: dump(dataroot, v) for v in versions}
    tmp = out_path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f)
    os.replace(tmp, out_path)


if __name__ == "__main__":
    main()
