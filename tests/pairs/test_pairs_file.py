import pytest

from covis_lightning.pairs.pairs_file import colmap_image_name, read_pairs, write_index_pairs, write_pairs


def test_round_trip_dedupes_and_keeps_order(tmp_path):
    path = tmp_path / "out" / "pairs.txt"
    n = write_pairs(path, [("a/x.png", "b.jpg"), ("b.jpg", "a/x.png"), ("c.PNG", "a/x.png")])
    assert n == 2
    assert path.read_text() == "a/x.png b.jpg\nc.PNG a/x.png\n"
    assert read_pairs(path) == [("a/x.png", "b.jpg"), ("c.PNG", "a/x.png")]
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def test_index_pairs_use_names(tmp_path):
    write_index_pairs(tmp_path / "p.txt", [(0, 2), (1, 2)], ["i0.png", "i1.png", "i2.png"])
    assert read_pairs(tmp_path / "p.txt") == [("i0.png", "i2.png"), ("i1.png", "i2.png")]


def test_names_with_spaces_are_refused_and_nothing_is_written(tmp_path):
    path = tmp_path / "pairs.txt"
    with pytest.raises(ValueError, match=r"'my photo.jpg'.*cannot represent"):
        write_pairs(path, [("ok.jpg", "my photo.jpg")])
    assert not path.exists()
    with pytest.raises(ValueError, match="my photo.jpg"):
        colmap_image_name(tmp_path / "my photo.jpg", tmp_path)


def test_self_pair_refused(tmp_path):
    with pytest.raises(ValueError, match="itself"):
        write_pairs(tmp_path / "p.txt", [("a.png", "a.png")])


def test_colmap_names_are_relative_posix(tmp_path):
    assert colmap_image_name(tmp_path / "sub" / "dir" / "IMG_1.JPG", tmp_path) == "sub/dir/IMG_1.JPG"
    with pytest.raises(ValueError, match="not inside the image root"):
        colmap_image_name("/elsewhere/x.png", tmp_path)


def test_read_rejects_malformed_rows_with_file_and_line(tmp_path):
    path = tmp_path / "pairs.txt"
    path.write_text("# comment\n\na.png b.png\nonly_one.png\n")
    with pytest.raises(ValueError, match=r"pairs.txt:4: expected two image names"):
        read_pairs(path)


def test_read_accepts_a_byte_order_mark_and_crlf(tmp_path):
    path = tmp_path / "pairs.txt"
    path.write_bytes("a.jpg B.jpg\r\nc.png d.JPG\r\n".encode("utf-8-sig"))  # as Notepad saves it
    assert read_pairs(path) == [("a.jpg", "B.jpg"), ("c.png", "d.JPG")]
