"""Two writers of the same cached gallery file at once (two campaign workers on a cold cache)."""

import threading
import time
from pathlib import Path

from sim.world.gallery import _atomic_write


def test_concurrent_writers_of_one_file_both_succeed_and_leave_one_whole_file(tmp_path: Path):
    target = tmp_path / "tile_0001.json"
    start = threading.Barrier(2)
    errors: list[BaseException] = []

    def writer(text: str) -> None:
        def write(p: Path) -> None:
            with open(p, "w") as f:
                f.write(text[: len(text) // 2])
                start.wait()  # both writers hold a half-written temporary file here
                time.sleep(0.05)
                f.write(text[len(text) // 2 :])

        try:
            _atomic_write(target, write)
        except BaseException as e:  # noqa: BLE001 - the test reports any failure of a writer
            errors.append(e)

    texts = ["A" * 1000, "B" * 1000]
    threads = [threading.Thread(target=writer, args=(t,)) for t in texts]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert errors == []
    assert target.read_text() in texts  # one writer's whole file, never a mix or a half
    assert [p.name for p in tmp_path.iterdir()] == [target.name]  # no temporary left behind
