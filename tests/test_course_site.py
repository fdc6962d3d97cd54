"""The course site (``c2f.course.site``): a static book of the executed notebooks.

The fast tests read the book's source that :func:`write_book_source` writes (the table of contents,
the landing page, the prepared copies of the notebooks) and need neither Jupyter Book nor a
browser. The slow tests build the site once with Jupyter Book 1 and read every page in headless
Chromium (the system's, as in ``tests/test_browser.py``; never a downloaded one), served over HTTP
from a local ``http.server`` thread: that is how a course site is read, every asset a page asks for
comes back with a status (a missing figure is a 404, not a silent gap), and a request to any other
host is caught and refused, so that "offline" is checked rather than assumed.
"""

import functools
import hashlib
import http.server
import json
import re
import threading
from pathlib import Path

import pytest
from conftest import REPO_ROOT, need_extra

from c2f.course.site import build_site, readme_notebook_table, write_book_source
from c2f.errors import C2FError

NOTEBOOKS = REPO_ROOT / "notebooks"
README = REPO_ROOT / "README.md"
WIDGET_MIME = "application/vnd.jupyter.widget-view+json"
STATIC_NOTE = "need a running kernel"
ERROR_OUTPUTS = ".output.traceback, .output.stderr"  # what myst-nb renders for an error and for stderr
MATH_S = 60_000  # ms for MathJax to typeset a page on two busy cores


def quiet(_message):
    pass


def book_order(folder: Path) -> list[str]:
    """The order the book must have: the numbered notebooks by name, then the appendices A1, A2, ..."""
    names = sorted(path.stem for path in folder.glob("*.ipynb"))
    numbered = [name for name in names if re.match(r"\d\d_", name)]
    appendices = sorted((name for name in names if re.match(r"A\d+_", name)), key=lambda n: int(n[1 : n.index("_")]))
    return numbered + appendices


def notebook(*cells: dict) -> dict:
    return {"cells": list(cells), "metadata": {}, "nbformat": 4, "nbformat_minor": 5}


def markdown(text: str) -> dict:
    return {"cell_type": "markdown", "metadata": {}, "source": text}


def code(source: str, outputs=()) -> dict:
    return {"cell_type": "code", "metadata": {}, "source": source, "outputs": list(outputs), "execution_count": 1}


def tiny_course(top: Path, names: list[str], readme_rows: list[str]) -> tuple[Path, Path]:
    """A notebooks folder of one-cell notebooks and a README whose notebook table lists ``readme_rows``."""
    folder = top / "notebooks"
    folder.mkdir(parents=True)
    for name in names:
        cells = [markdown(f"# {name} — a title\n\n**Paper sections.** Sec. III."), code("x = 1")]
        (folder / f"{name}.ipynb").write_text(json.dumps(notebook(*cells)))
    table = ["| notebook | what it teaches | paper |", "|---|---|---|"]
    table += [f"| `{name}` | what {name} teaches | IV-A |" for name in readme_rows]
    readme = top / "README.md"
    readme.write_text("\n".join(["# A course", "", "## Notebooks", "", "Intro.", "", *table, "", "## Tests", ""]))
    return folder, readme


def toc_files(source: Path) -> dict[str, list[str]]:
    toc = json.loads((source / "_toc.yml").read_text())  # JSON, which is YAML
    return {part["caption"]: [chapter["file"] for chapter in part["chapters"]] for part in toc["parts"]}


def digest(folder: Path) -> dict[str, str]:
    return {path.name: hashlib.sha256(path.read_bytes()).hexdigest() for path in sorted(folder.glob("*.ipynb"))}


@pytest.fixture(scope="module")
def book_source(tmp_path_factory):
    """The book's source written from the repository's notebooks and README."""
    before = digest(NOTEBOOKS)
    source = tmp_path_factory.mktemp("course-site") / "book"
    written = write_book_source(source, NOTEBOOKS, README, log=quiet)
    return {"dir": source, "written": written, "notebooks_before": before}


def test_toc_lists_every_notebook_in_order(book_source):
    files = toc_files(book_source["dir"])
    listed = [name for caption in ("Notebooks", "Appendix") for name in files.get(caption, [])]
    assert listed == book_order(NOTEBOOKS)
    assert sorted(listed) == sorted(path.stem for path in NOTEBOOKS.glob("*.ipynb")), "a notebook is left out"
    assert json.loads((book_source["dir"] / "_toc.yml").read_text())["root"] == "index"


def test_landing_page_table_has_a_linked_row_per_notebook_with_the_readmes_columns(book_source):
    landing = (book_source["dir"] / "index.md").read_text()
    rows = [line for line in landing.splitlines() if line.startswith("| [`")]
    linked = [re.match(r"\| \[`([^`]+)`\]\(([^)]+)\)", row).groups() for row in rows]
    assert linked == [(name, f"{name}.ipynb") for name in book_order(NOTEBOOKS)]
    _, readme_rows, _ = readme_notebook_table(README)
    for row in readme_rows:  # read from the README, not copied: its text is on the landing page
        assert f"| {row['teaches']} | {row['paper']} |" in landing, row["notebook"]


def test_every_notebook_of_the_book_was_saved_executed(book_source):
    assert book_source["written"]["unexecuted"] == [], "the site shows committed outputs: run and save these"


def test_building_the_source_writes_nothing_into_notebooks(book_source):
    assert digest(NOTEBOOKS) == book_source["notebooks_before"]


def test_every_widget_cell_is_followed_by_the_static_page_note_and_no_widget_output_is_left(book_source):
    widget_cells = 0
    for path in sorted(book_source["dir"].glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        for index, cell in enumerate(cells):
            source = "".join(cell["source"])
            if cell["cell_type"] == "code" and re.search(r"^\s*(import|from) ipywidgets", source, re.MULTILINE):
                widget_cells += 1
                assert STATIC_NOTE in "".join(cells[index + 1]["source"]), f"{path.name}, cell {index + 1}"
            assert not any(WIDGET_MIME in out.get("data", {}) for out in cell.get("outputs", [])), path.name
    assert widget_cells == sum(page["widget_cells"] for page in book_source["written"]["pages"]) > 0


def test_every_notebook_page_keeps_its_paper_sections_in_its_first_cells(book_source):
    for path in sorted(book_source["dir"].glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        assert "paper sections" in "".join("".join(cell["source"]) for cell in cells[:2]).lower(), path.name


def test_appendices_get_their_own_caption_in_number_order_and_a_landing_row_without_a_readme_row(tmp_path):
    names = ["02_two", "01_one", "A10_ten", "A2_two", "A1_one", "scratch"]
    folder, readme = tiny_course(tmp_path, names, readme_rows=["01_one", "02_two"])
    written = write_book_source(tmp_path / "book", folder, readme, log=quiet)
    assert toc_files(tmp_path / "book") == {
        "Notebooks": ["01_one", "02_two"],
        "Appendix": ["A1_one", "A2_two", "A10_ten"],
    }
    assert written["left_out"] == ["scratch.ipynb"]
    landing = (tmp_path / "book" / "index.md").read_text()
    assert "| [`A10_ten`](A10_ten.ipynb) | A10_ten — a title | — |" in landing
    assert "| [`01_one`](01_one.ipynb) | what 01_one teaches | IV-A |" in landing


def test_a_notebook_without_paper_sections_gets_the_readmes_paper_column(tmp_path):
    folder, readme = tiny_course(tmp_path, ["01_one"], readme_rows=["01_one"])
    (folder / "01_one.ipynb").write_text(json.dumps(notebook(markdown("# 01 — one"), code("x = 1"))))
    write_book_source(tmp_path / "book", folder, readme, log=quiet)
    cells = json.loads((tmp_path / "book" / "01_one.ipynb").read_text())["cells"]
    assert "Paper sections" in cells[1]["source"] and "IV-A" in cells[1]["source"]


def test_a_notebook_with_an_error_output_fails_the_build_naming_the_notebook_and_the_cell(tmp_path):
    folder, readme = tiny_course(tmp_path, ["01_one", "02_two"], readme_rows=["01_one", "02_two"])
    error = {"output_type": "error", "ename": "ZeroDivisionError", "evalue": "division by zero", "traceback": []}
    cells = [markdown("# 02 — two"), code("x = 1"), code("1 / 0", [error])]
    (folder / "02_two.ipynb").write_text(json.dumps(notebook(*cells)))
    with pytest.raises(C2FError, match=r"02_two\.ipynb, cell 3 .*ZeroDivisionError"):
        write_book_source(tmp_path / "book", folder, readme, log=quiet)


# --- the built site in Chromium ---------------------------------------------------------------


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site, built once with Jupyter Book (and MathJax from sphinx-mathjax-offline)."""
    need_extra("jupyter_book", "course")
    need_extra("sphinx-mathjax-offline", "course")
    return build_site(tmp_path_factory.mktemp("course-site-html") / "site", NOTEBOOKS, README, log=quiet)


class QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):
        pass


@pytest.fixture(scope="module")
def server(site):
    """The site on a free local port, from a thread of this process; stopped however the tests end."""
    handler = functools.partial(QuietHandler, directory=site["out_dir"])
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}"
    finally:
        httpd.shutdown()
        httpd.server_close()


@pytest.fixture(scope="module")
def guarded(browser, server):
    """A browser page that may reach only the site's server: any other request is recorded and refused,
    and so is every response of the server that is not a success."""
    context = browser.new_context()
    record = {"foreign": [], "failed": []}

    def route(request_route):
        if request_route.request.url.startswith(server + "/"):
            request_route.continue_()
        else:
            record["foreign"].append(request_route.request.url)
            request_route.abort()

    context.route("**/*", route)
    page = context.new_page()
    page.on("response", lambda response: response.ok or record["failed"].append(f"{response.status} {response.url}"))
    page.on("requestfailed", lambda request: record["failed"].append(f"failed {request.url}"))
    try:
        yield page, record
    finally:
        context.close()


TITLE_JS = """() => {
    const heading = document.querySelector("article h1");
    if (!heading) return null;
    const copy = heading.cloneNode(true);
    copy.querySelectorAll(".headerlink").forEach((link) => link.remove());
    return copy.textContent.trim();
}"""
IMAGES_JS = """async () => Promise.all(Array.from(document.images).map(async (image) => {
    try { await image.decode(); } catch (error) { /* naturalWidth stays 0 */ }
    return {src: image.getAttribute("src"), width: image.naturalWidth, output: !!image.closest(".cell_output")};
}))"""
TYPESET_JS = """() => Array.from(document.querySelectorAll("article .math"))
    .every((math) => math.querySelector("mjx-container"))"""
LANDING_LINKS_JS = """() => Array.from(document.querySelectorAll("article table a")).map((a) => [a.textContent.trim(),
    a.getAttribute("href")])"""


def expected_titles() -> list[str]:
    """The landing page's title (the README's first heading), then each notebook's first heading."""
    titles = [README.read_text().splitlines()[0].removeprefix("# ")]
    for name in book_order(NOTEBOOKS):
        cells = json.loads((NOTEBOOKS / f"{name}.ipynb").read_text())["cells"]
        text = "\n".join("".join(cell["source"]) for cell in cells if cell["cell_type"] == "markdown")
        titles.append(next(line[2:].strip() for line in text.splitlines() if line.startswith("# ")))
    return titles


def figure_outputs(name: str) -> int:
    """The committed figures of a notebook: outputs with an image (widget outputs draw none)."""
    cells = json.loads((NOTEBOOKS / f"{name}.ipynb").read_text())["cells"]
    outputs = [out for cell in cells for out in cell.get("outputs", []) if WIDGET_MIME not in out.get("data", {})]
    return sum(any(mime.startswith("image/") for mime in out.get("data", {})) for out in outputs)


@pytest.fixture(scope="module")
def visits(site, server, guarded):
    """Every page of the site loaded once in Chromium: what each shows, by page name."""
    page, _ = guarded
    seen = {}
    for entry in site["pages"]:
        response = page.goto(f"{server}/{entry['html']}", wait_until="load")
        if page.locator("article .math").count():
            page.wait_for_function(TYPESET_JS, timeout=MATH_S)
        seen[entry["name"]] = {
            "status": response.status,
            "title": page.evaluate(TITLE_JS),
            "images": page.evaluate(IMAGES_JS),
            "errors": page.locator(ERROR_OUTPUTS).count(),
            "text": page.locator("article").inner_text(),
            "notes": page.locator(".admonition.note", has_text=STATIC_NOTE).count(),
            "math": page.locator("article .math").count(),
            "typeset": page.locator("article mjx-container").count(),
            "links": page.evaluate(LANDING_LINKS_JS),
        }
    return seen


@pytest.mark.slow
def test_the_site_has_a_page_per_notebook_after_its_landing_page(site):
    assert [page["name"] for page in site["pages"]] == ["index", *book_order(NOTEBOOKS)]
    assert site["page_count"] == len(site["pages"]) and site["build_seconds"] > 0
    assert all((Path(site["out_dir"]) / page["html"]).is_file() for page in site["pages"])


@pytest.mark.slow
def test_every_page_loads_and_every_figure_is_present_and_decoded(site, visits, guarded):
    _, record = guarded
    assert record["failed"] == [], "a page asked for something the site lacks"
    figures = 0
    for name, seen in visits.items():
        assert seen["status"] == 200, name
        assert [image for image in seen["images"] if image["width"] == 0] == [], f"{name}: an image did not decode"
        shown = sum(image["output"] for image in seen["images"])
        assert shown == (figure_outputs(name) if name != "index" else 0), f"{name}: {shown} figures"
        figures += shown
    assert figures > 0


@pytest.mark.slow
def test_no_page_shows_an_error_output(visits):
    assert {name: seen["errors"] for name, seen in visits.items() if seen["errors"]} == {}
    assert all("Traceback (most recent call last)" not in seen["text"] for seen in visits.values())


@pytest.mark.slow
def test_the_landing_page_links_every_notebook_to_its_page(visits):
    links = visits["index"]["links"]
    assert links == [[name, f"{name}.html"] for name in book_order(NOTEBOOKS)]
    titles = expected_titles()[1:]
    assert [visits[name]["title"] for name, _ in links] == titles


@pytest.mark.slow
def test_every_notebook_page_shows_its_paper_sections_and_a_static_note_per_widget_cell(site, visits):
    for page in site["pages"][1:]:
        seen = visits[page["name"]]
        assert "Paper sections" in seen["text"], page["name"]
        assert seen["notes"] == page["widget_cells"], page["name"]
    assert sum(visits[name]["notes"] for name in visits) > 0


@pytest.mark.slow
def test_next_and_previous_links_walk_the_book_in_order(site, server, guarded):
    page, _ = guarded
    expected = expected_titles()
    page.goto(f"{server}/index.html", wait_until="load")
    forward = [page.evaluate(TITLE_JS)]
    while page.locator("a.right-next").count() and len(forward) <= len(expected):
        with page.expect_navigation(wait_until="load"):
            page.locator("a.right-next").click()
        forward.append(page.evaluate(TITLE_JS))
    assert forward == expected
    backward = [forward[-1]]
    while page.locator("a.left-prev").count() and len(backward) <= len(expected):
        with page.expect_navigation(wait_until="load"):
            page.locator("a.left-prev").click()
        backward.append(page.evaluate(TITLE_JS))
    assert backward == expected[::-1]


@pytest.mark.slow
def test_the_site_fetches_nothing_from_the_network_and_typesets_its_formulas_itself(site, visits, guarded):
    _, record = guarded
    assert site["remote_assets"] == {}, "a page loads a script or stylesheet over the network"
    assert record["foreign"] == [], "a page asked another host for something"
    with_math = {name: (seen["math"], seen["typeset"]) for name, seen in visits.items() if seen["math"]}
    assert "03_architecture" in with_math and all(typeset >= math for math, typeset in with_math.values())
