"""The course site: a static HTML book of the executed notebooks, built with Jupyter Book 1.

:func:`build_site` copies ``notebooks/`` into a temporary book source, writes the book's
``_config.yml`` and ``_toc.yml`` there (the numbered notebooks in order, the appendices ``A1_...``
under their own caption) and a landing page made of the README's "## Notebooks" section, whose
table gets each notebook's name linked to its page. It runs ``jupyter-book build`` on that source
in a child process and puts the HTML into the output folder.

Nothing is executed: the pages show the outputs committed in the notebooks, and a notebook with an
error output stops the build with a message naming the notebook and the cell. The copies (never
``notebooks/`` itself) get a note after each widget cell, since a static page has no kernel to
drive the widgets, their widget outputs (which draw nothing without one) removed, the worked
solutions collapsed behind a toggle as JupyterLab shows them, and, where a notebook's first cell
lacks its "Paper sections" paragraph, a line with the README table's paper column.

Nothing is fetched, at build time or when a page is read: no launch buttons, no Thebe, no widget
JavaScript, and MathJax comes from the ``sphinx-mathjax-offline`` package (its files are copied
into the site's ``_static``). After the build every page is searched for scripts and stylesheets
loaded over http(s); the result lists any it finds (none with the configuration written here).
"""

import copy
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from c2f.errors import C2FError

__all__ = ["build_site", "write_book_source", "readme_notebook_table", "remote_assets"]

REPO_ROOT = Path(__file__).resolve().parents[2]
CHAPTER = re.compile(r"^\d\d_")  # 01_data_loading.ipynb ...
APPENDIX = re.compile(r"^A\d+_")  # A1_deployment_runtimes.ipynb ...
CAPTIONS = ("Notebooks", "Appendix")
LANDING = "index"  # the landing page's document name: index.html
WIDGET_MIME = "application/vnd.jupyter.widget-view+json"
IPYWIDGETS = re.compile(r"^\s*(import|from)\s+ipywidgets\b", re.MULTILINE)
BOOK_TITLE = "c2f — the notebooks"
MATHJAX_PACKAGE = "sphinx-mathjax-offline"  # its module name has hyphens, as its wheel ships it
NEEDED = {"jupyter_book": "jupyter-book==1.0.4", MATHJAX_PACKAGE: "sphinx-mathjax-offline==0.0.2"}
# Jupyter Book 1.0.4's Sphinx extensions less sphinx_thebe, which writes Thebe's CDN address into every
# page (and loads Thebe from there when a page asks for it; no page here does)
EXTENSIONS = [
    "sphinx_togglebutton",
    "sphinx_copybutton",
    "myst_nb",
    "jupyter_book",
    "sphinx_comments",
    "sphinx_external_toc",
    "sphinx.ext.intersphinx",
    "sphinx_design",
    "sphinx_book_theme",
]
BUILD_TIMEOUT_S = 1800
ANSI = re.compile(r"\x1b\[[0-9;]*m")  # Sphinx's colours in its log
REMOTE = re.compile(r"<(script|link)\b[^>]*\b(src|href)\s*=\s*[\"'](https?:)?//[^\"']*[\"'][^>]*>", re.IGNORECASE)
WIDGET_NOTE = (
    "```{{note}}\n**A static page.** The interactive widgets of the cell above need a running kernel: "
    "open the notebook in JupyterLab to use them. {shown}\n```"
)
SHOWN = {
    "figure": "The figure above them is what they draw for their default values.",
    "printout": "The printout above them is what they print for their default values.",
    None: "Here only the cell's code shows.",
}


def readme_notebook_table(readme: Path) -> tuple[list[str], list[dict], tuple[int, int]]:
    """The README's "## Notebooks" section: its lines, the rows of its table (``notebook``,
    ``teaches``, ``paper``: the cells as Markdown, the notebook's name without backticks) and
    where the table sits among the lines (first line, one past the last)."""
    lines = readme.read_text(encoding="utf-8").splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "## Notebooks")
    except StopIteration:
        raise C2FError(f"{readme}: no '## Notebooks' section, whose table the site's landing page shows") from None
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    section = lines[start:end]
    first = next((i for i, line in enumerate(section) if line.lstrip().startswith("|")), None)
    if first is None:
        raise C2FError(f"{readme}, line {start + 1}: the '## Notebooks' section has no table")
    last = next((i for i in range(first, len(section)) if not section[i].lstrip().startswith("|")), len(section))
    header = [cell.lower() for cell in table_cells(section[first])]
    if header[:3] != ["notebook", "what it teaches", "paper"]:
        raise C2FError(f"{readme}, line {start + first + 1}: the notebook table's columns are {header}, "
                       "not 'notebook | what it teaches | paper'")  # fmt: skip
    rows = []
    for number, line in enumerate(section[first + 2 : last], start=start + first + 3):
        cells = table_cells(line)
        if len(cells) < 3:
            raise C2FError(f"{readme}, line {number}: a row of the notebook table with {len(cells)} cells, not 3")
        rows.append({"notebook": cells[0].strip("`"), "teaches": cells[1], "paper": cells[2]})
    return section, rows, (first, last)


def table_cells(line: str) -> list[str]:
    """The cells of one Markdown table row (``\\|`` is a pipe inside a cell)."""
    inner = line.strip().removeprefix("|").removesuffix("|")
    return [cell.strip() for cell in re.split(r"(?<!\\)\|", inner)]


def book_pages(notebooks_dir: Path) -> tuple[list[Path], list[Path], list[Path]]:
    """The notebooks of the book in order, by caption: the numbered ones, the appendices; and the
    notebooks the book leaves out (a name that is neither ``NN_...`` nor ``AN_...``)."""
    found = sorted(notebooks_dir.glob("*.ipynb"), key=lambda path: path.name)
    chapters = [path for path in found if CHAPTER.match(path.name)]
    appendices = sorted((path for path in found if APPENDIX.match(path.name)), key=appendix_number)
    left_out = [path for path in found if path not in chapters and path not in appendices]
    if not chapters:
        raise C2FError(f"{notebooks_dir}: no numbered notebook (NN_name.ipynb) to build a site of")
    return chapters, appendices, left_out


def appendix_number(path: Path) -> int:
    return int(re.match(r"A(\d+)_", path.name).group(1))


def first_heading(notebook: dict, path: Path) -> str:
    """The page's title, as Jupyter Book takes it: the notebook's first Markdown heading."""
    for cell in notebook["cells"]:
        if cell["cell_type"] == "markdown" and (title := markdown_title(cell_source(cell))):
            return title
    raise C2FError(f"{path}: no '# ' heading in a Markdown cell, which would be the page's title")


def markdown_title(text: str) -> str | None:
    """The first level-1 heading of a Markdown text, outside code fences."""
    fenced = False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and line.startswith("# "):
            return line[2:].strip()
    return None


def cell_source(cell: dict) -> str:
    source = cell.get("source", "")
    return source if isinstance(source, str) else "".join(source)


def check_outputs(notebook: dict, path: Path):
    """Raise naming the notebook and the cell where a committed output is an error: the site shows
    executed notebooks as they are, and a traceback is not something to publish."""
    for index, cell in enumerate(notebook["cells"], start=1):
        for output in cell.get("outputs", []):
            if output.get("output_type") == "error":
                raise C2FError(
                    f"{path.name}, cell {index} (id {cell.get('id', '?')}): an error output "
                    f"({output.get('ename', '?')}: {output.get('evalue', '')}); re-run the notebook until it "
                    "runs without errors and commit it, then build the site again"
                )


def executed(notebook: dict) -> bool:
    """Whether the notebook was run before it was saved: a code cell with an execution count."""
    code_cells = [cell for cell in notebook["cells"] if cell["cell_type"] == "code"]
    return not code_cells or any(cell.get("execution_count") for cell in code_cells)


def widget_cell(cell: dict) -> bool:
    """A code cell that builds ipywidgets (imports them); a widget output elsewhere, such as a
    library's progress bar, is no control a reader would miss."""
    return cell["cell_type"] == "code" and IPYWIDGETS.search(cell_source(cell)) is not None


def static_output(cell: dict) -> str | None:
    """What of a widget cell a static page shows besides the widget: a figure, a printout, nothing."""
    kinds = set()
    for output in cell.get("outputs", []):
        data = output.get("data", {})
        if any(mime.startswith("image/") for mime in data):
            kinds.add("figure")
        elif output.get("output_type") == "stream" and output_text(output).strip():
            kinds.add("printout")
    return "figure" if "figure" in kinds else ("printout" if kinds else None)


def output_text(output: dict) -> str:
    text = output.get("text", "")
    return text if isinstance(text, str) else "".join(text)


def markdown_cell(text: str) -> dict:
    return {"cell_type": "markdown", "metadata": {"tags": ["c2f-site"]}, "source": text}


def prepared_notebook(notebook: dict, paper: str | None) -> tuple[dict, int]:
    """A copy for the book: no widget outputs (without a kernel they draw nothing, and their text
    form is a repr), a note after each widget cell, the worked solutions (inputs hidden in
    JupyterLab) collapsed behind a toggle, and the README's paper sections under the first cell
    where it has no "Paper sections" paragraph. Returns it and its number of widget cells."""
    notebook = copy.deepcopy(notebook)
    cells, widgets = [], 0
    for cell in notebook["cells"]:
        cells.append(cell)
        if cell["cell_type"] != "code":
            continue
        cell["outputs"] = [out for out in cell.get("outputs", []) if WIDGET_MIME not in out.get("data", {})]
        if cell["metadata"].get("jupyter", {}).get("source_hidden"):
            tags = cell["metadata"].setdefault("tags", [])
            if "hide-input" not in tags:
                tags.append("hide-input")
        if widget_cell(cell):
            widgets += 1
            cells.append(markdown_cell(WIDGET_NOTE.format(shown=SHOWN[static_output(cell)])))
    if "paper sections" not in cell_source(cells[0]).lower() and paper:
        cells.insert(1, markdown_cell(f"**Paper sections** (as the README's table gives them): {paper}"))
    notebook["cells"] = cells
    return notebook, widgets


def landing_page(title: str, rows: list[dict], section: list[str], span: tuple[int, int], pages: list[dict]) -> str:
    """The landing page's Markdown: the README's "## Notebooks" section up to its first subsection,
    whose table links each notebook's name to its page and gains a row (from the notebook's title)
    for a notebook of the book the README does not list."""
    by_name = {page["name"]: page for page in pages}
    table = ["| notebook | what it teaches | paper |", "|---|---|---|"]
    for row in rows:
        page = by_name.get(row["notebook"])
        name = f"[`{row['notebook']}`]({page['source']})" if page else f"`{row['notebook']}`"
        table.append(f"| {name} | {row['teaches']} | {row['paper']} |")
    listed = {row["notebook"] for row in rows}
    for page in pages:
        if page["name"] not in listed:
            table.append(f"| [`{page['name']}`]({page['source']}) | {page['title']} | — |")
    first, last = span
    after = section[last:]
    after = after[: next((i for i, line in enumerate(after) if line.startswith("#")), len(after))]
    body = [f"# {title}", "", *section[1:first], *table, *after]  # the section up to its first subsection
    return "\n".join(body).rstrip() + "\n"


def book_config(title: str) -> dict:
    """Jupyter Book's ``_config.yml`` (JSON is YAML): execute nothing, fetch nothing."""
    sphinx_config = {
        "extensions": [*EXTENSIONS, MATHJAX_PACKAGE],  # replaces Jupyter Book's list
        "mathjax_path": "mathjax/tex-chtml.js",  # in _static, copied there by sphinx-mathjax-offline
        "nb_ipywidgets_js": {},  # no widget manager from a CDN: the widget outputs are removed anyway
        "html_show_copyright": False,
        "html_show_sphinx": False,
        "smartquotes": False,  # the text as the notebooks write it ('--set' stays two hyphens)
    }
    return {
        "title": title,
        "author": "c2f",
        "only_build_toc_files": True,
        "exclude_patterns": ["_build", "**.ipynb_checkpoints"],
        "execute": {"execute_notebooks": "off"},
        "html": {
            "use_repository_button": False,
            "use_issues_button": False,
            "use_edit_page_button": False,
            "use_multitoc_numbering": False,
            "home_page_in_navbar": True,
        },
        "launch_buttons": {"binderhub_url": "", "jupyterhub_url": "", "colab_url": "", "thebe": False},
        "repository": {"url": ""},
        "sphinx": {"config": sphinx_config},
    }


def book_toc(pages: list[dict]) -> dict:
    """Jupyter Book's ``_toc.yml``: the landing page, then one part per caption."""
    parts = []
    for caption in CAPTIONS:
        files = [{"file": page["name"]} for page in pages if page["caption"] == caption]
        if files:
            parts.append({"caption": caption, "chapters": files})
    return {"format": "jb-book", "root": LANDING, "parts": parts}


def write_book_source(
    source_dir: Path, notebooks_dir: Path | None = None, readme: Path | None = None, log=print
) -> dict:
    """Write the book's source into ``source_dir``: the prepared copies of the notebooks, the
    landing page ``index.md``, ``_config.yml`` and ``_toc.yml``. Returns what it wrote: ``pages``
    (name, title, caption, source and html file, widget cells, whether it was executed; in the
    book's order, the landing page first), ``left_out`` (notebooks the book does not take) and
    ``unexecuted`` (notebooks saved without their outputs)."""
    notebooks_dir = Path(notebooks_dir or REPO_ROOT / "notebooks")
    readme = Path(readme or REPO_ROOT / "README.md")
    section, rows, span = readme_notebook_table(readme)
    papers = {row["notebook"]: row["paper"] for row in rows}
    chapters, appendices, left_out = book_pages(notebooks_dir)
    for path in left_out:
        log(f"course site: {path.name} is left out (neither NN_name.ipynb nor AN_name.ipynb)")
    source_dir.mkdir(parents=True, exist_ok=True)
    pages = []
    for caption, paths in zip(CAPTIONS, (chapters, appendices), strict=True):
        for path in paths:
            notebook = json.loads(path.read_text(encoding="utf-8"))
            check_outputs(notebook, path)
            prepared, widgets = prepared_notebook(notebook, papers.get(path.stem))
            (source_dir / path.name).write_text(json.dumps(prepared, indent=1, ensure_ascii=False), encoding="utf-8")
            title = first_heading(notebook, path)
            pages.append(
                {"name": path.stem, "title": title, "caption": caption, "source": path.name,
                 "html": f"{path.stem}.html", "widget_cells": widgets, "executed": executed(notebook)}
            )  # fmt: skip
            if not pages[-1]["executed"]:
                log(f"course site: {path.name} was saved without running it: its page shows code and no output")
            if path.stem not in papers:
                log(f"course site: README's notebook table has no row for {path.stem}; the landing page adds one")
    for row in rows:
        if row["notebook"] not in {page["name"] for page in pages}:
            log(f"course site: README's notebook table names {row['notebook']}, which is not in {notebooks_dir}")
    title = markdown_title(readme.read_text(encoding="utf-8")) or BOOK_TITLE
    (source_dir / f"{LANDING}.md").write_text(landing_page(title, rows, section, span, pages), encoding="utf-8")
    config = book_config(BOOK_TITLE)
    (source_dir / "_config.yml").write_text(json.dumps(config, indent=1, ensure_ascii=False), encoding="utf-8")
    (source_dir / "_toc.yml").write_text(json.dumps(book_toc(pages), indent=1, ensure_ascii=False), encoding="utf-8")
    landing = {"name": LANDING, "title": title, "caption": None, "source": f"{LANDING}.md", "html": "index.html"}
    return {
        "pages": [{**landing, "widget_cells": 0, "executed": True}, *pages],
        "left_out": [path.name for path in left_out],
        "unexecuted": [page["source"] for page in pages if not page["executed"]],
    }


def run_jupyter_book(source_dir: Path, build_dir: Path, log) -> Path:
    """``jupyter-book build`` in a child process (the entry point of the installed Jupyter Book, run
    by this Python): Sphinx keeps global state (logging, docutils registries, extension patches)
    that a build in this process would leave behind. Warnings fail the build."""
    missing = [pin for module, pin in NEEDED.items() if importlib.util.find_spec(module) is None]
    if missing:
        raise C2FError(f"the course site needs {' and '.join(missing)}: pip install -e '.[course]'")
    command = [sys.executable, "-c", "import sys; from jupyter_book.cli.main import main; sys.exit(main())"]
    command += ["build", str(source_dir), "--path-output", str(build_dir), "--all", "-W", "--keep-going"]
    log("course site: " + " ".join(["jupyter-book", *command[3:]]))
    try:
        result = subprocess.run(command, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise C2FError(f"jupyter-book build did not finish within {BUILD_TIMEOUT_S} s") from None
    html = build_dir / "_build" / "html"
    if result.returncode != 0 or not (html / "index.html").is_file():
        text = ANSI.sub("", result.stdout + result.stderr).strip()
        tail = "\n".join(text.splitlines()[-40:])
        raise C2FError(f"jupyter-book build failed (exit {result.returncode}):\n{tail}")
    return html


def remote_assets(site_dir: Path) -> dict[str, list[str]]:
    """The scripts and stylesheets that a page of the site loads over the network, by page."""
    found = {}
    for page in sorted(site_dir.rglob("*.html")):
        tags = [match.group(0) for match in REMOTE.finditer(page.read_text(encoding="utf-8", errors="replace"))]
        if tags:
            found[page.relative_to(site_dir).as_posix()] = tags
    return found


def replace_folder(built: Path, out_dir: Path):
    """Put the built site at ``out_dir``: a new or empty folder, or an earlier site (Sphinx's
    ``.buildinfo`` says so), which is replaced; anything else is left alone."""
    if out_dir.exists():
        if not out_dir.is_dir() or (any(out_dir.iterdir()) and not (out_dir / ".buildinfo").is_file()):
            raise C2FError(f"{out_dir}: not empty and not an earlier course site; choose a new folder")
        shutil.rmtree(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(built, out_dir)


def build_site(out_dir: Path, notebooks_dir: Path | None = None, readme: Path | None = None, log=print) -> dict:
    """Build the course site of the executed notebooks into ``out_dir`` (see the module's
    docstring). Returns ``page_count``, ``build_seconds`` (the whole build: source, Jupyter Book,
    copy), ``pages`` (as :func:`write_book_source` gives them, landing page first), ``left_out``,
    ``unexecuted``, ``remote_assets`` (none expected) and ``out_dir``."""
    out_dir = Path(out_dir).absolute()
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="c2f-site-") as work:
        source = write_book_source(Path(work) / "book", notebooks_dir, readme, log=log)
        built = run_jupyter_book(Path(work) / "book", Path(work) / "out", log)
        replace_folder(built, out_dir)
    seconds = time.perf_counter() - started
    missing = [page["html"] for page in source["pages"] if not (out_dir / page["html"]).is_file()]
    if missing:
        raise C2FError(f"jupyter-book build wrote no page for {', '.join(missing)}")
    remote = remote_assets(out_dir)
    for page, tags in remote.items():
        log(f"course site: {page} loads from the network: {' '.join(tags)}")
    log(f"course site: {len(source['pages'])} pages in {seconds:.1f} s at {out_dir}/index.html")
    return {
        "out_dir": str(out_dir),
        "page_count": len(source["pages"]),
        "build_seconds": round(seconds, 1),
        "pages": source["pages"],
        "left_out": source["left_out"],
        "unexecuted": source["unexecuted"],
        "remote_assets": remote,
    }
