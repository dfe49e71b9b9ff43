"""Strict YAML for user files: UTF-8 only, no duplicate keys, every error one line."""

import pytest
import yaml

from service.yaml_input import UniqueKeySafeLoader, YamlInputError, parse_yaml_text, read_yaml_file


def test_a_nested_duplicate_key_gives_its_dotted_path_and_both_lines():
    with pytest.raises(YamlInputError, match=r"^f.yaml: robot.speed: duplicate key at line 4 "
                                             r"\(first given at line 3\); keep one$"):
        parse_yaml_text("setup: x\nrobot:\n  speed: 1\n  speed: 2\n", "f.yaml")


def test_a_duplicate_key_inside_a_list_entry_gives_the_index():
    with pytest.raises(YamlInputError,
                       match=r"planes\[1\].normal: duplicate key at line 4 \(first given at li"):
        parse_yaml_text("planes:\n  - {normal: 1}\n  - {normal: 1,\n     normal: 2}\n", "f.yaml")


def test_the_loader_is_a_safe_loader_and_refuses_python_objects():
    assert issubclass(UniqueKeySafeLoader, yaml.SafeLoader)
    with pytest.raises(YamlInputError, match=r"f.yaml: not valid YAML at line 1"):
        parse_yaml_text("a: !!python/object/apply:os.system ['true']\n", "f.yaml")


def test_merge_keys_are_not_duplicates():
    doc = parse_yaml_text("base: &b {x: 1, y: 2}\nother:\n  <<: *b\n  y: 3\n", "f.yaml")
    assert doc["other"] == {"x": 1, "y": 3}


def test_equal_values_under_different_keys_are_fine():
    assert parse_yaml_text("a: 1\nb: 1\nc: {a: 1}\n", "f.yaml") == {"a": 1, "b": 1, "c": {"a": 1}}


def test_a_latin1_file_names_the_byte_and_its_line(tmp_path):
    p = tmp_path / "f.yaml"
    p.write_bytes("a: 1\nname: Zürich\n".encode("latin-1"))
    with pytest.raises(YamlInputError, match=r"f.yaml: not UTF-8 text \(byte 0xfc at line 2, "
                                             r"column 8\); save the file as UTF-8"):
        read_yaml_file(p)


def test_a_control_character_is_one_line():
    with pytest.raises(YamlInputError) as e:
        parse_yaml_text("a: \x07\n", "f.yaml")
    assert str(e.value) == ("f.yaml: not valid YAML: character #x0007 at position 3 is not "
                            "allowed in YAML text")


def test_a_syntax_error_is_one_line_with_line_and_column():
    with pytest.raises(YamlInputError) as e:
        parse_yaml_text("a: [1, 2\nb: 3\n", "f.yaml")
    assert "\n" not in str(e.value)
    assert str(e.value).startswith("f.yaml: not valid YAML at line ")


def test_a_dataset_with_a_duplicate_key_is_refused(tmp_path):
    from service.dataset import DatasetError, load_dataset

    (tmp_path / "dataset.yaml").write_text("format: handeye-dataset/1\nsetup: eye_to_hand\n"
                                           "setup: eye_in_hand\n")
    with pytest.raises(DatasetError, match=r"dataset.yaml: setup: duplicate key at line 3 .*"
                                           r"see docs/dataset-format.md"):
        load_dataset(tmp_path)


def test_a_dataset_that_is_not_utf8_is_refused_without_a_traceback(tmp_path):
    from service.dataset import DatasetError, load_dataset

    (tmp_path / "dataset.yaml").write_bytes("format: handeye-dataset/1\n# café\n".encode("cp1252"))
    with pytest.raises(DatasetError, match=r"dataset.yaml: not UTF-8 text"):
        load_dataset(tmp_path)
